"""The batched world: ``W`` independent worlds of ``V`` vehicle slots stepped together.

One :meth:`World.step` runs, for every world and vehicle at once: the scripted controllers (for
every slot; the learned slots' commands then replace theirs through one masked merge), the
kinematic bicycle model, projection onto the routes, lane changes, collisions, events, reward terms,
despawn and spawn. The world owns its random generator; front-ends own episode bookkeeping.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import Any

import torch

from mazone.accel import select_pair_ops
from mazone.core import reward as reward_mod
from mazone.core.control.idm import IDMParams
from mazone.core.control.mobil import mobil
from mazone.core.control.scripted import Control, ScriptedController
from mazone.core.dynamics import bicycle_step, clip_acceleration
from mazone.core.neighbors import Neighbors, path_positions, smallest_for
from mazone.core.observation import CompiledObserver, Observer, make_spec
from mazone.core.road import wrap_to_pi
from mazone.core.state import VehicleState
from mazone.scenarios.config import ScenarioConfig
from mazone.scenarios.registry import build_scenario

EVENT_NONE, EVENT_COLLISION, EVENT_OFF_ROAD, EVENT_ARRIVED, EVENT_TIMEOUT = range(5)
EVENT_NAMES = ("none", "collision", "off_road", "arrived", "timeout")
"""Event codes of a learned car's step (index = code)."""

ACCEL_RANGE = (-5.0, 5.0)
"""Physical acceleration of a continuous action of -1 / +1 [m/s^2] (highway-env ``ContinuousAction``)."""
STEER_RANGE = (-math.pi / 4, math.pi / 4)
"""Physical steering of a continuous action of -1 / +1 [rad] (highway-env ``ContinuousAction``)."""
TIME_WANTED = 1.5
"""IDM desired time headway [s] (highway-env ``IDMVehicle.TIME_WANTED``), randomised per car."""


@dataclass
class StepResult:
    """What one world step reports for the learned slots, ``[W, L]`` tensors."""

    event: torch.Tensor
    terms: dict[str, torch.Tensor]
    reward: torch.Tensor
    terminated: torch.Tensor
    truncated: torch.Tensor
    episode_length: torch.Tensor
    vid: torch.Tensor
    speed: torch.Tensor
    kpis: dict[str, torch.Tensor] = field(default_factory=dict)
    """The KPIs ``[W, L]`` of the cars of this step (:class:`mazone.core.kpi.KpiTracker`), when
    :meth:`World.step` was given a tracker; else empty."""


COMPILE_OPTIONS = {"cpp.simdlen": 1, "size_asserts": False}
"""Inductor options of the ``compile`` key. Scalar C++ loops: for the small batches compile is
for, the vectorized build is no faster, and inductor's vectorized casts of bool masks (the byte
views of :func:`mazone.core.tensor_ops.as_float`) do not compile. No size asserts in the
generated code: dynamo's guards already check every input's shape and strides (``dynamic=False``)."""


MAX_WORLDS = 2**20
"""The most worlds an engine holds (about 75 GiB of state at the intersection's 20 slots; 4,096
measured 300 MiB): more is a mistake (an allocator traceback otherwise)."""

SPAWN_CANDIDATES = 4
"""Spawn cells a respawning learned car tries (:meth:`World.spawn_learned`)."""

DENSE_SPAWN_ROWS = 512
"""A compiled engine checks the spawns of every learned slot in one graph (fixed shapes) up to this
many learned slots (``num_worlds * num_learned``); above it, the few slots that respawn are
checked on their own (the eager code: the same cars), which costs less than every slot."""

SPAWN_BUCKET_ROWS = 256
"""Above :data:`DENSE_SPAWN_ROWS` learned slots, a compiled engine checks up to this many
respawning slots in one graph of this fixed size (the respawning slots first, then other slots,
computed and dropped); more at once are checked eagerly. With random actions at 1,024 worlds x 8,
150-225 learned cars respawn a step; the respawns took 2.4 ms of a 24 ms step eagerly, 1.5 ms
this way (2 threads; the graph's fixed cost is the placement's passes over every slot)."""

ARRIVAL_BUCKET_WORLDS = 128
"""A compiled engine with more worlds checks the scripted arrivals of up to this many worlds with
an arrival in one graph of this fixed size (those worlds first, then worlds without one, which
place nothing); more at once are checked in the graph over every world. About 48 of 1,024
intersection worlds have an arrival in a step at the default density."""

LC_BLOCK_BEFORE_M, LC_BLOCK_BEFORE_S = 30.0, 3.0
"""MOBIL makes no lane change into a route with conflict zones (a merge) from
``LC_BLOCK_BEFORE_M`` m plus ``LC_BLOCK_BEFORE_S`` s of driving at the car's speed before them to
their end."""

PROJECT_WINDOW = 3
"""Segments (of ``ds`` = 0.5 m) searched on each side of a moved car's estimated arc length
(:meth:`World._project`). The estimate is the step's displacement along the route's direction at
the last projection; on a curve of radius ``R`` a car at lateral offset ``e`` (towards the centre)
advances ``R / (R - e)`` times as fast along the centreline, which the window covers (1.5 m) for
a step of 1.5 m up to ``e = R / 2``."""

SPAWN_STOP_ROOM = 15.0
"""[m] of a scripted arrival's centre distance to the car ahead that its stop may not use (a car
length and the IDM's minimum gap): the arrival's speed is at most
``sqrt(v_lead^2 + 2 b (d_lead - SPAWN_STOP_ROOM))`` with ``b`` the IDM's comfortable deceleration."""

_SPAWN_FIELDS = ("alive", "x", "y", "speed", "length", "route", "prev_route", "s")
"""The state fields the spawn checks read (:func:`mazone.core.neighbors.path_positions` and the gaps)."""


def flagged_first(flags: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Indices along ``dim`` that put the ``True`` entries of the bool ``flags`` first and the
    others after them, each in their order: a stable sort of ``~flags``, computed as a stable
    partition (each entry's rank among its kind, scattered; linear, where a sort took 3x as long
    on 8,192 flags). Small masks keep the one sort (fewer ops)."""
    if flags.numel() < 1024:
        return torch.argsort((~flags).to(torch.int8), dim=dim, stable=True)
    f = flags.long()
    n_true = f.sum(dim, keepdim=True)
    pos = torch.where(flags, f.cumsum(dim) - 1, n_true + (1 - f).cumsum(dim) - 1)
    shape = [1] * flags.dim()
    shape[dim] = flags.shape[dim]
    idx = torch.arange(flags.shape[dim], device=flags.device).view(shape).expand_as(pos)
    return torch.empty_like(pos).scatter_(dim, pos, idx)


def _select_worlds(st: VehicleState, idx: torch.Tensor) -> VehicleState:
    """The rows ``idx`` of the spawn fields of ``st`` (a partial state: copies, not views)."""
    sub = object.__new__(VehicleState)
    for name in _SPAWN_FIELDS:
        setattr(sub, name, getattr(st, name)[idx])
    return sub


def check_seed(seed: Any, what: str = "seed") -> int | None:
    """``None`` or a non-negative integer below 2**63 (numpy integers too) as ``int``; else
    ``ValueError`` naming the value."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or not 0 <= int(seed) < 2**63:
        raise ValueError(f"{what} must be None or an integer in [0, 2**63) (got {seed!r})")
    return int(seed)


def resolve_device(device: str | torch.device) -> torch.device:
    """``torch.device(device)``; ``ValueError`` naming the value for an unknown or absent device
    (and for ``meta``, which holds no data)."""
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise ValueError(f"device must be a torch device such as 'cpu' or 'cuda' (got {device!r}): {exc}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r}: CUDA is not available on this machine (use 'cpu')")
    if dev.type == "meta":
        raise ValueError(f"device {device!r} holds no data: use 'cpu' or 'cuda'")
    if dev.type not in ("cpu", "cuda"):
        try:  # mps, xpu, ...: present in this build and on this machine?
            torch.empty(1, device=dev)
        except (RuntimeError, AssertionError, NotImplementedError):  # torch's text: a dispatcher dump
            raise ValueError(f"device {device!r} is not available in this torch build or here; use 'cpu'") from None
    return dev


class CompileError(RuntimeError):
    """``compile=True`` and torch.compile could not build the engine (e.g. no C++ compiler)."""


def _is_compile_failure(exc: BaseException) -> bool:
    """Whether ``exc`` comes from dynamo / inductor building a graph (not from the engine's code)."""
    import torch._dynamo.exc as dynamo_exc

    kinds: tuple[type, ...] = (dynamo_exc.BackendCompilerFailed,)
    try:
        from torch._inductor.exc import InductorError

        kinds += (InductorError,)
    except ImportError:  # pragma: no cover (older torch)
        pass
    return isinstance(exc, kinds)


def _inductor_backend(gm: Any, example_inputs: Any) -> Any:
    """Inductor with :data:`COMPILE_OPTIONS` (one module-level function: dynamo reuses compiled
    graphs across engines only for the same backend object)."""
    from torch._inductor.compile_fx import compile_fx

    return compile_fx(gm, example_inputs, config_patches=COMPILE_OPTIONS)


RECOMPILE_LIMIT = 64
"""Dynamo's per-function graph limit while compiled engines exist (its default is 8). The engine's
functions are shared code: every compiled engine of a process with other shapes (``num_worlds``,
``num_learned``) or constants (reward weights, controller parameters) adds one graph to each, and
past the limit dynamo silently runs the function eagerly. Building a compiled engine raises
``torch._dynamo.config.recompile_limit`` to at least this (and the accumulated limit to 16 times it)."""


def _raise_recompile_limits() -> None:
    """:data:`RECOMPILE_LIMIT` (never lowers a limit the user set higher)."""
    import torch._dynamo.config as dynamo_config

    # torch before 2.7 names them cache_size_limit / accumulated_cache_size_limit.
    for name, old, limit in (
        ("recompile_limit", "cache_size_limit", RECOMPILE_LIMIT),
        ("accumulated_recompile_limit", "accumulated_cache_size_limit", 16 * RECOMPILE_LIMIT),
    ):
        key = name if hasattr(dynamo_config, name) else old
        setattr(dynamo_config, key, max(getattr(dynamo_config, key), limit))


def compile_fn(fn: Any) -> Any:
    """``torch.compile(fn)`` with inductor and :data:`COMPILE_OPTIONS` (fixed shapes). The options
    are applied while compiling only: passed as ``options=``, dynamo patches inductor's config
    around every call of the compiled function (about 16 us each, 3-4 calls per step)."""
    return torch.compile(fn, dynamic=False, backend=_inductor_backend)


class World:
    """``num_worlds`` worlds of ``cfg.num_learned`` learned and ``cfg.num_scripted`` scripted slots.

    Args:
        cfg: validated scenario config.
        num_worlds: number of independent worlds ``W``.
        device: torch device.
        seed: seed of the world's random generator.
    """

    def __init__(self, cfg: ScenarioConfig, num_worlds: int, device: str | torch.device = "cpu", seed: int = 0) -> None:
        seed = check_seed(seed)
        if isinstance(num_worlds, bool) or not isinstance(num_worlds, numbers.Integral) or num_worlds < 1:
            raise ValueError(f"num_worlds must be an integer >= 1 (got {num_worlds!r})")
        num_worlds = int(num_worlds)
        if num_worlds > MAX_WORLDS:
            raise ValueError(f"num_worlds must be at most {MAX_WORLDS} (got {num_worlds})")
        self.cfg = cfg
        self.device = resolve_device(device)
        self.num_worlds = num_worlds
        self.num_learned = cfg.num_learned
        self.num_slots = cfg.num_learned + cfg.num_scripted
        if self.num_slots < 1:
            raise ValueError("num_learned + num_scripted must be >= 1")
        self.scenario = build_scenario(cfg).to(self.device)
        self.routes = self.scenario.routes
        self.params = IDMParams()
        self.dt = float(cfg.dt)
        self.weights = reward_mod.resolve_weights(cfg.reward)
        self.spec = make_spec(
            cfg.num_neighbors,
            cfg.lookahead_points,
            cfg.lookahead_spacing,
            cfg.neighbor_radius,
            self.scenario.speed_scale,
            self.scenario.off_road_lateral,
        )
        self.observer = (CompiledObserver if cfg.compile else Observer)(
            self.spec,
            self.routes,
            cfg.num_learned,
            cfg.num_neighbors,
            cfg.lookahead_points,
            cfg.lookahead_spacing,
            cfg.neighbor_radius,
            self.scenario.extent,
            self.scenario.lane_neighbors,
            self.device,
        )
        self.proj_ahead = int(math.ceil(45.0 * self.dt / self.routes.ds)) + 2
        self.gen = torch.Generator(device=self.device)
        self.gen.manual_seed(int(seed))
        self.state = VehicleState.empty(num_worlds, self.num_slots, cfg.num_learned, self.device)
        self.next_vid = torch.zeros(num_worlds, dtype=torch.long, device=self.device)
        self.must_yield = torch.zeros(num_worlds, self.num_slots, dtype=torch.bool, device=self.device)
        self.hit = torch.zeros_like(self.must_yield)
        """``[W, V]`` slots that overlapped another car in the last step (before removal)."""
        self.stats = {
            "spawn_conflicts": 0,
            "scripted_collisions": 0,
            "scripted_spawned": 0,
            "scripted_exited": 0,
            "scripted_exited_60s": 0,
            "lane_changes": 0,
        }
        e = self.scenario.entry_routes
        self._entry_count = (e >= 0).sum(1)
        self._learned_count = (self.scenario.learned_routes >= 0).sum(1)
        self._tick = 0
        self._lc_phase = torch.zeros(num_worlds, dtype=torch.long, device=self.device)
        self.pair_ops = select_pair_ops(self.device)
        """The pair part of the controllers and of the collision test: the native kernels where they
        build, else the torch reference (the same decisions)."""
        self.controller = ScriptedController(
            self.routes,
            self.scenario.conflicts,
            self.scenario.control_neighbors,
            self.pair_ops,
            smallest_for(cfg.compile),
        )
        # No MOBIL lane change into a route from 30 m plus 3 s of driving before to the end of its
        # conflict zones (a merge section: MOBIL does not see the merging cars, whose lane is not
        # on the route; a car changing lanes 30 m before it at 24 m/s met a ramp car already merging).
        self._lc_block: tuple[torch.Tensor, torch.Tensor] | None = None
        conf = self.scenario.conflicts
        if conf is not None and self.scenario.lane_neighbors is not None:
            inf = float("inf")
            self._lc_block = (
                torch.where(conf.exists, conf.s_in, inf).amin(1) - LC_BLOCK_BEFORE_M,
                torch.where(conf.exists, conf.s_out, -inf).amax(1),
            )
        if not cfg.compile:
            self._refresh_control()
            return
        try:  # the first graphs compile here: a machine without a working C++ compiler fails now
            self._compile()
            self._refresh_control()
            self._precompile_spawns()
        except Exception as exc:  # dynamo / inductor wrap the cause in their own exception types
            if not _is_compile_failure(exc):
                raise
            lines = str(exc).strip().splitlines()
            raise CompileError(
                f"compile=True: torch.compile could not build the engine ({type(exc).__name__}"
                f"{': ' + lines[0] if lines else ''}). Inductor needs a working C++ compiler; "
                "without one, run the eager engine: compile=False (mazone train: --no-compile)"
            ) from exc

    def _compile(self) -> None:
        """``compile``: the step up to the spawns (:meth:`_core`: dynamics with the route
        projection, lane changes, collisions, outcome, the next scripted commands) and the
        observation become inductor graphs; the parts are compiled on their own too, for the
        eager callers (reset's warm-up, spawns). Their inputs keep fixed shapes, so each compiles
        once per world. The compiled functions are instance attributes, which the engine's
        ``state_dict`` skips (they hold no state)."""
        _raise_recompile_limits()
        self.scripted_control = compile_fn(self.scripted_control)  # type: ignore[method-assign]
        self.observer.observe = compile_fn(self.observer.observe)  # type: ignore[method-assign]
        self._move = compile_fn(self._move)  # type: ignore[method-assign]
        self._learned_lanes = compile_fn(self._learned_lanes)  # type: ignore[method-assign]
        self._outcome = compile_fn(self._outcome)  # type: ignore[method-assign]
        self._core = compile_fn(self._core)  # type: ignore[method-assign]
        self._spawn_learned_dense = compile_fn(self._spawn_learned_rows)
        self._spawn_scripted_rows = compile_fn(self._spawn_scripted_rows)  # type: ignore[method-assign]

    # ------------------------------------------------------------------ random helpers
    def _rand(self, *shape: int) -> torch.Tensor:
        return torch.rand(*shape, generator=self.gen, device=self.device)

    # ------------------------------------------------------------------ reset
    def reset(self, seed: int | None = None, warmup_s: float = 8.0, spawn_learned: bool = True) -> None:
        """Empty the worlds, let scripted traffic flow in for ``warmup_s`` seconds, place learned cars."""
        seed = check_seed(seed)
        if seed is not None:
            self.gen.manual_seed(int(seed))
        self.state = VehicleState.empty(self.num_worlds, self.num_slots, self.num_learned, self.device)
        self.next_vid.zero_()
        self.must_yield.zero_()
        self._tick = 0
        self._lc_phase = (self._rand(self.num_worlds) * 1e6).long()
        self._refresh_control()
        for _ in range(int(round(warmup_s / self.dt))):
            self._tick += 1
            self._advance(None)  # eager lane changes (they count themselves)
            self._refresh_control()
            self._spawn_scripted(rate=3.0)
        if spawn_learned and self.num_learned:
            # One learned slot after the other (batched over worlds, at reset only): each car's
            # clearance check sees the learned cars placed before it, and it may try every cell.
            n_cells = int(self.scenario.learned_cells.shape[0])
            for slot in range(self.num_learned):
                mask = torch.zeros(self.num_worlds, self.num_learned, dtype=torch.bool, device=self.device)
                mask[:, slot] = True
                self.spawn_learned(mask, candidates=n_cells, dense=False)
        self._refresh_control()

    # ------------------------------------------------------------------ control
    def scripted_control(self) -> Control:
        """Scripted commands for every slot in the current state (learned slots included).

        Also refreshes :attr:`must_yield` (the right-of-way decision, observed by learned cars)
        and :attr:`nb` (the control neighbour lists, which the collision test reuses)."""
        ctl, self.nb = self.controller(self.state, self.must_yield, self.params, self.dt)
        self.must_yield = ctl.must_yield
        return ctl

    def _refresh_control(self) -> None:
        """Compute the scripted commands for the next step on the current state."""
        self.ctl = self.scripted_control()

    def _zero_control(self, mask: torch.Tensor) -> None:
        """Cars placed after the control was computed coast for their first step (they enter on
        the centreline at a safe speed) and yield to nobody yet."""
        ctl = self.ctl
        ctl.accel = torch.where(mask, 0.0, ctl.accel)
        ctl.steer = torch.where(mask, 0.0, ctl.steer)
        self.must_yield = self.must_yield & ~mask
        ctl.must_yield = self.must_yield

    def scripted_learned_actions(self) -> torch.Tensor:
        """The scripted controller's commands for the learned slots as continuous actions ``[W, L, 2]``."""
        ctl = self.ctl
        sl = slice(0, self.num_learned)
        a = (ctl.accel[:, sl] / ACCEL_RANGE[1]).clamp(-1, 1)
        s = (ctl.steer[:, sl] / STEER_RANGE[1]).clamp(-1, 1)
        return torch.stack([a, s], -1)

    # ------------------------------------------------------------------ step
    def _advance(
        self, learned_cmd: tuple[torch.Tensor, torch.Tensor] | None, tick: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Controls, dynamics, projection, lane changes, collisions. Returns ``hit [W, V]`` and
        the number of lane changes when :meth:`_lane_changes` did not count them itself.

        The caller advances ``_tick`` (a Python int: inside a compiled :meth:`_core` it would be a
        guard that fails every step; there the tick comes as the tensor ``tick``)."""
        self._move(self.ctl.accel, self.ctl.steer, learned_cmd)
        changes = None
        if self.scenario.lane_neighbors is not None:
            changes = self._lane_changes(tick)
        self.hit = self._hits()
        return self.hit, changes

    def _hits(self) -> torch.Tensor:
        """``[W, V]`` slots overlapping one of their (alive) control neighbours."""
        st, nb = self.state, self.nb
        alive_j = nb.gather(st.alive)  # fresh: spawns happened since
        valid = nb.valid & nb.row(st.alive) & alive_j
        return self.pair_ops.collisions(st.x, st.y, st.heading, st.length, st.width, nb.idx, valid)

    def _core(
        self,
        accel: torch.Tensor,
        steer: torch.Tensor,
        s_before: torch.Tensor,
        tick: torch.Tensor | None,
        kpi: Any = None,
    ) -> tuple[dict[str, Any], torch.Tensor]:
        """A step up to the spawns: dynamics, lane changes, collisions, outcome, the next scripted
        commands and, with a ``kpi`` tracker, the learned cars' KPIs (with ``compile``, one
        compiled graph). Returns the :class:`StepResult` fields and the step's counts (scripted
        collisions, exits, exits within 60 s[, lane changes])."""
        n_l = self.num_learned
        if kpi is not None:  # the KPIs read the learned slots only, which the spawns after it leave
            kpi.sync(dense=True)
            heading0, alive0 = self.state.heading[:, :n_l].clone(), self.state.alive[:, :n_l].clone()
        hit, changes = self._advance((accel, steer), tick)
        fields, counts = self._outcome(s_before, hit)
        if kpi is not None:
            fields["kpis"] = kpi.step(heading0, alive0)
        self._refresh_control()
        if changes is not None:
            counts = torch.cat([counts, changes.view(1).to(counts.dtype)])
        return fields, counts

    def _move(
        self, accel: torch.Tensor, steer: torch.Tensor, learned_cmd: tuple[torch.Tensor, torch.Tensor] | None
    ) -> None:
        """Dynamics of every alive car with the scripted commands (the learned slots' own where
        given), waiting times, projection onto the routes (in place)."""
        st, routes, dt = self.state, self.routes, self.dt
        if learned_cmd is not None and self.num_learned:
            la, ls = learned_cmd
            pad = self.num_slots - self.num_learned
            accel = torch.where(st.learned, torch.nn.functional.pad(la, (0, pad)), accel)
            steer = torch.where(st.learned, torch.nn.functional.pad(ls, (0, pad)), steer)
        accel = clip_acceleration(st.speed, accel)
        x, y, h, v = bicycle_step(st.x, st.y, st.heading, st.speed, accel, steer, st.length, dt)
        alive = st.alive
        # The step's displacement along the route's direction at the last projection (heading -
        # heading error): the arc length advances by about that much (see _project).
        h_r = st.heading - st.heading_err
        advance = (x - st.x) * torch.cos(h_r) + (y - st.y) * torch.sin(h_r)
        st.prev_accel.copy_(st.accel)
        st.odometer.add_(torch.where(alive, torch.hypot(x - st.x, y - st.y), 0.0))
        st.x.copy_(torch.where(alive, x, st.x))
        st.y.copy_(torch.where(alive, y, st.y))
        st.heading.copy_(torch.where(alive, wrap_to_pi(h), st.heading))
        st.speed.copy_(torch.where(alive, v, st.speed))
        st.accel.copy_(torch.where(alive, accel, 0.0))
        st.steer.copy_(torch.where(alive, steer, 0.0))
        st.age.add_(alive.long())
        front = st.s + st.length / 2
        waiting = alive & (st.speed < 0.5) & (front < routes.stop_s[st.route] - 0.5)
        st.wait.copy_(torch.where(waiting, st.wait + dt, torch.where(front > routes.stop_s[st.route], 0.0, st.wait)))
        self._project(advance)

    def _project(self, advance: torch.Tensor | None = None) -> None:
        """Arc length, lateral offset and heading error of every alive car on its route. After a
        move, ``advance`` ``[W, V]`` is the estimated change of arc length: the segments from
        :data:`PROJECT_WINDOW` before to as many after the estimate are searched (the same window
        eager and compiled). Without it (a car that changed routes, in place), the segments
        around the last arc length, up to the distance driven in one step ahead."""
        st, routes = self.state, self.routes
        pos = torch.stack([st.x, st.y], -1)
        if advance is not None:
            hint = st.s + torch.where(st.alive, advance, 0.0)
            s, lat, rh = routes.project(st.route, pos, hint, back=PROJECT_WINDOW, ahead=PROJECT_WINDOW)
        else:
            # The window only needs to cover the distance driven in one step (a compiled engine
            # takes the widest window, a fixed shape, instead of reading the top speed back).
            ahead = self.proj_ahead
            if not self.cfg.compile:
                v_max = float(st.speed.abs().max()) if st.speed.numel() else 0.0
                ahead = min(ahead, int(math.ceil(v_max * self.dt / routes.ds)) + 2)
            s, lat, rh = routes.project(st.route, pos, st.s, back=2, ahead=ahead)
        st.s.copy_(torch.where(st.alive, s, st.s))
        st.lateral.copy_(torch.where(st.alive, lat, st.lateral))
        st.heading_err.copy_(torch.where(st.alive, wrap_to_pi(st.heading - rh), st.heading_err))

    def _lane_changes(self, tick: torch.Tensor | None = None) -> torch.Tensor | None:
        """MOBIL for scripted cars; learned cars are assigned the lane they are closest to.

        Eager: MOBIL runs on the worlds that decide this step and the lane changes are added to
        ``stats``. Inside the compiled core (``tick`` given): on every world, masked (no
        data-dependent selection), and the number of lane changes is returned (the same decisions)."""
        st, routes, p = self.state, self.routes, self.params
        nb = self.scenario.lane_neighbors
        assert nb is not None
        st.lc_timer.add_(self.dt)
        done = (st.prev_route != st.route) & (st.lateral.abs() < 1.0)
        st.prev_route.copy_(torch.where(done, st.route, st.prev_route))
        # No lane changes in the entry zone, where cars spawned this step are not yet in the
        # neighbour lists.
        active = (~st.learned) & st.alive & (st.lc_timer >= p.lane_change_delay - self.dt / 2)
        active &= (st.prev_route == st.route) & (st.s > routes.spawn_s[st.route] + 40.0)
        # Each world decides once per lane-change delay, worlds in turn (a random phase each), so
        # that one step only runs MOBIL on a fraction of the worlds.
        period = max(1, int(round(p.lane_change_delay / self.dt)))
        active &= (((self._tick if tick is None else tick) + self._lc_phase) % period == 0).unsqueeze(1)
        compiled = tick is not None  # inside the compiled core
        if compiled:
            # Every world; a fresh Neighbors: the state moved since the lists were made.
            cand = Neighbors(idx=self.nb.idx, valid=self.nb.valid, k_first=self.nb.k_first)
            choice = mobil(st, routes, nb, p, cand, active, dense=True)
        else:
            wsel = active.any(1).nonzero().flatten()
            if not wsel.numel():
                self._learned_lanes()
                return None
            sub = VehicleState(**{k: v[wsel] for k, v in vars(st).items()})
            # The state moved since the neighbour lists were made: gather afresh (no cache).
            cand = self.nb.select(wsel)
            choice = st.route.clone()
            choice[wsel] = mobil(sub, routes, nb, p, cand, active[wsel])
        if self._lc_block is not None:
            b_in, b_out = self._lc_block
            start = b_in[choice] - LC_BLOCK_BEFORE_S * st.speed
            into_zone = (choice != st.route) & (st.s > start) & (st.s < b_out[choice])
            choice = torch.where(into_zone, st.route, choice)
        changed = choice != st.route
        st.lc_timer.copy_(torch.where(active, 0.0, st.lc_timer))
        st.prev_route.copy_(torch.where(changed, st.route, st.prev_route))
        st.route.copy_(choice)
        self._learned_lanes()
        if compiled:
            return changed.sum()
        self.stats["lane_changes"] += int(changed.sum())
        return None

    def _learned_lanes(self) -> None:
        """Learned cars drive on the lane they are closest to (route switch past half a lane
        width, then a fresh projection); ``prev_route`` records a lane they straddle."""
        st, routes, nb = self.state, self.routes, self.scenario.lane_neighbors
        assert nb is not None
        half_w = 0.5 * routes.gather(routes.width, st.route, routes.point_index(st.s))
        lane_nb = nb[st.route]
        go_right = st.learned & (st.lateral > half_w) & (lane_nb[..., 1] >= 0)
        go_left = st.learned & (st.lateral < -half_w) & (lane_nb[..., 0] >= 0)
        new_route = torch.where(go_right, lane_nb[..., 1], torch.where(go_left, lane_nb[..., 0], st.route))
        st.route.copy_(new_route)
        self._project()
        lane_nb = nb[st.route]
        side = torch.where(st.lateral > 0, 1, 0)
        other = lane_nb.gather(-1, side.unsqueeze(-1)).squeeze(-1)
        straddle = st.learned & (st.lateral.abs() > 1.0) & (other >= 0)
        st.prev_route.copy_(torch.where(straddle, other, torch.where(st.learned, st.route, st.prev_route)))

    def step(self, accel: torch.Tensor, steer: torch.Tensor, kpi: Any = None) -> StepResult:
        """Advance every world by ``dt`` with the learned slots' physical commands.

        Args:
            accel: ``[W, L]`` acceleration [m/s^2] of the learned slots.
            steer: ``[W, L]`` front-wheel angle [rad] of the learned slots.
            kpi: a :class:`mazone.core.kpi.KpiTracker` of this world to step with the cars
                (inside the compiled core: no graph of its own); its KPIs in ``result.kpis``.

        Learned slots that finish (collision, off road, arrival, timeout) are left dead; the caller
        decides whether to respawn them (:meth:`spawn_learned`).
        """
        n_l = self.num_learned
        s_before = self.state.s[:, :n_l].clone()
        self._tick += 1
        tick = torch.tensor(self._tick, device=self.device) if self.cfg.compile else None
        fields, counts = self._core(accel, steer, s_before, tick, kpi)
        result = StepResult(**fields)
        collided_s, exited, exited_60, *changes = counts.tolist()
        self.stats["scripted_collisions"] += collided_s
        self.stats["scripted_exited"] += exited
        self.stats["scripted_exited_60s"] += exited_60
        if changes:
            self.stats["lane_changes"] += changes[0]
        self._spawn_scripted()
        return result

    def _outcome(self, s_before: torch.Tensor, hit: torch.Tensor) -> tuple[dict[str, Any], torch.Tensor]:
        """Events, reward terms and reward of the learned slots (the :class:`StepResult` fields);
        removes finished cars (learned: their event; scripted: crashed or past their route end).
        Also returns the step's counts of scripted collisions, exits and exits within 60 s."""
        st, routes = self.state, self.routes
        n_l = self.num_learned
        sl = slice(0, n_l)
        alive_l = st.alive[:, sl]
        collided = hit[:, sl] & alive_l
        off_road = (st.lateral[:, sl].abs() > self.scenario.off_road_lateral) & alive_l & ~collided
        arrived = (st.s[:, sl] >= st.goal_s[:, sl]) & alive_l & ~collided & ~off_road
        terminated = collided | off_road | arrived
        truncated = (st.age[:, sl] >= self.cfg.max_steps) & alive_l & ~terminated
        event = torch.zeros_like(st.vid[:, sl])
        event = torch.where(truncated, EVENT_TIMEOUT, event)
        event = torch.where(arrived, EVENT_ARRIVED, event)
        event = torch.where(off_road, EVENT_OFF_ROAD, event)
        event = torch.where(collided, EVENT_COLLISION, event)
        trip = (st.goal_s[:, sl] - st.start_s[:, sl]).clamp(min=1.0)
        jerk = (st.accel[:, sl] - st.prev_accel[:, sl]) / self.dt
        terms = {
            "progress": torch.where(alive_l, (st.s[:, sl] - s_before) / trip, 0.0),
            "arrived": arrived.float(),
            "collision": collided.float(),
            "off_road": off_road.float(),
            "comfort": torch.where(alive_l, (st.accel[:, sl] / 5.0) ** 2 + (jerk / 50.0) ** 2, 0.0),
        }
        fields = {
            "event": event,
            "terms": terms,
            "reward": reward_mod.combine(terms, self.weights),
            "terminated": terminated,
            "truncated": truncated,
            "episode_length": st.age[:, sl].clone(),
            "vid": st.vid[:, sl].clone(),
            "speed": st.speed[:, sl].clone(),
        }
        # Scripted cars: crashed ones are removed, those past their route end leave.
        scripted = st.alive & ~st.learned
        crash_s = hit & scripted
        exit_s = scripted & (st.s >= routes.end_s[st.route])
        counts = torch.stack(
            [
                (hit & scripted & ~(hit & st.learned).any(1, keepdim=True)).sum(),
                exit_s.sum(),
                (exit_s & (st.age.float() * self.dt <= 60.0)).sum(),
            ]
        )
        st.alive.copy_(st.alive & ~crash_s & ~exit_s)
        done = terminated | truncated
        st.alive[:, sl] &= ~done
        return fields, counts

    # ------------------------------------------------------------------ spawning
    def _spawn_scripted(self, rate: float = 1.0) -> None:
        """Poisson arrivals at every entry (``traffic_density`` per second); an arrival enters when
        its entry is clear and a scripted slot is free. Eager, only worlds with an arrival are
        examined; with ``compile``, every world in one compiled graph (when any has an arrival), or,
        above :data:`ARRIVAL_BUCKET_WORLDS` worlds, that many worlds, those with an arrival first."""
        n_s = self.num_slots - self.num_learned
        if n_s == 0 or self.cfg.traffic_density <= 0:
            return
        w_n, e_n = self.num_worlds, self.scenario.entry_routes.shape[0]
        u = self._rand(4, w_n, e_n)
        arrive = u[0] < self.cfg.traffic_density * self.dt * rate
        if self.cfg.compile:
            has = arrive.any(1)
            n_a = int(has.sum())
            if n_a == 0:
                return
            if w_n > ARRIVAL_BUCKET_WORLDS and n_a <= ARRIVAL_BUCKET_WORLDS:  # the worlds with one first
                worlds = flagged_first(has)[:ARRIVAL_BUCKET_WORLDS]
                arrive, u = arrive[worlds], u[:, worlds]
            else:
                worlds = torch.arange(w_n, device=self.device)
            spawned, mask = self._spawn_scripted_rows(worlds, arrive, u, dense=True)
            spawned = int(spawned)
            if spawned:  # drawn only when a car enters, as eager
                self._lane_change_phases(mask)
        else:
            wsel = arrive.any(1).nonzero().flatten()
            if wsel.numel() == 0:
                return
            spawned = int(self._spawn_scripted_rows(wsel, arrive[wsel], u[:, wsel], dense=False)[0])
        self.stats["scripted_spawned"] += spawned

    def _spawn_scripted_rows(
        self, wsel: torch.Tensor, arrive: torch.Tensor, u: torch.Tensor, dense: bool
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`_spawn_scripted` in the worlds ``wsel`` (``arrive [A, E]``, random numbers
        ``u [4, A, E]``); returns the number of cars placed and their slots ``[W, V]``. ``dense``
        (the compiled call, on every world): no data-dependent early exit, and the lane-change
        phases of the new cars are left to the caller (drawn only when a car enters, as eager).
        The semantics do not depend on whether the call runs compiled (dynamo may run it eager)."""
        st, routes, sd = self.state, self.routes, self.scenario
        e_n = sd.entry_routes.shape[0]
        sub = _select_worlds(st, wsel)
        pick = (u[1] * self._entry_count).long().clamp(max=sd.entry_routes.shape[1] - 1)
        route = sd.entry_routes[torch.arange(e_n, device=self.device).expand_as(pick), pick]
        s0 = routes.spawn_s[route]
        gap = path_positions(sub, routes, route) - s0.unsqueeze(-1)  # [A, E, V]
        alive = sub.alive.unsqueeze(1) & ~torch.isnan(gap)
        v_lim = routes.gather(routes.speed_limit, route, routes.point_index(s0))
        near = alive & (gap > -12.0) & (gap < 12.0 + 1.5 * v_lim.unsqueeze(-1))
        arrive = arrive & ~near.any(-1)
        d_lead, j_lead = torch.where(alive & (gap > 0), gap, 1e6).min(-1)
        v_lead = sub.speed.gather(1, j_lead)
        spread = self.cfg.behavior_randomization
        v0 = 1.0 - 2 * spread * u[2]
        speed = torch.where(d_lead < 60.0, torch.minimum(v_lead, v0 * v_lim), v0 * v_lim)
        # Never faster than the car can stop behind the car ahead at the IDM's comfortable
        # deceleration (a leader farther than 60 m may stand at the end of a queue, e.g. one
        # backed up along a merge ramp); binds only where that leader is slow.
        room = (d_lead - SPAWN_STOP_ROOM).clamp(min=0.0)
        speed = torch.minimum(speed, torch.sqrt(v_lead * v_lead - 2 * self.params.comfort_acc_min * room))
        tw = TIME_WANTED * (1 + spread * (2 * u[3] - 1))
        empty = ~sub.alive
        empty[:, : self.num_learned] = False
        rank = torch.cumsum(empty.long(), 1) - 1
        take = empty & (rank < arrive.sum(1, keepdim=True))
        if not dense and not bool(take.any()):
            return take.sum(), take
        entry = flagged_first(arrive, dim=1).gather(1, rank.clamp(0, e_n - 1))

        a_n, v_n = take.shape
        w_rows = wsel.repeat_interleave(v_n)
        j_rows = torch.arange(v_n, device=self.device).repeat(a_n)

        def rows(t: torch.Tensor) -> torch.Tensor:
            return t.gather(1, entry).reshape(-1)

        mask = self._place_rows(
            w_rows,
            j_rows,
            take.reshape(-1),
            rows(route),
            rows(s0),
            rows(speed),
            rows(v0),
            rows(tw),
            None,
            phases=not dense,
        )
        return take.sum(), mask

    def _place_rows(
        self,
        w: torch.Tensor,
        j: torch.Tensor,
        ok: torch.Tensor,
        route: torch.Tensor,
        s0: torch.Tensor,
        speed: torch.Tensor,
        v0: torch.Tensor,
        time_wanted: torch.Tensor,
        goal: torch.Tensor | None,
        phases: bool = True,
    ) -> torch.Tensor:
        """New cars in the distinct slots ``(w, j)`` (``[P]`` each) where ``ok [P]``, the other
        rows keeping their slots' values (written back); the other arguments are ``[P]`` per row.
        Returns the mask ``[W, V]`` of the new cars. Only the ``P`` slots of each state field are
        read and written (the centreline sampled there), not every slot: compiled, the writes are
        in place at those slots (the respawn and arrival graphs wrote 25 whole fields before, a
        ``where`` over every slot: 0.3 ms a step at 1,024 worlds). ``phases=False``: the
        lane-change timers' random phases are left to the caller (:meth:`_lane_change_phases`
        after a compiled placement, whose graph draws nothing)."""
        st, routes = self.state, self.routes
        if torch.compiler.is_compiling():  # fixed shapes: every row, the others written back

            def put(field: torch.Tensor, value: torch.Tensor | float | bool) -> None:
                cur = field[w, j]
                new = value.to(field.dtype) if isinstance(value, torch.Tensor) else torch.full_like(cur, value)
                field.index_put_((w, j), torch.where(ok, new, cur))

            mask = torch.zeros_like(st.alive).index_put((w, j), ok)
        else:  # the rows placed only, through flat indices (fewer and cheaper ops than 2-D indexing)
            sel = ok.nonzero().squeeze(1)
            w, j, route, s0, speed, v0, time_wanted = (
                t.index_select(0, sel) for t in (w, j, route, s0, speed, v0, time_wanted)
            )
            goal = None if goal is None else goal.index_select(0, sel)
            flat = w * st.alive.shape[1] + j

            def put(field: torch.Tensor, value: torch.Tensor | float | bool) -> None:
                if isinstance(value, torch.Tensor):
                    field.view(-1).index_copy_(0, flat, value.to(field.dtype))
                else:
                    field.view(-1).index_fill_(0, flat, value)

            mask = torch.zeros_like(st.alive)
            mask.view(-1).index_fill_(0, flat, True)
        new_ids = self.next_vid.unsqueeze(1) + torch.cumsum(mask.long(), 1) - 1
        self.next_vid.add_(mask.long().sum(1))

        pos, head = routes.sample(route, s0)
        put(st.x, pos[:, 0])
        put(st.y, pos[:, 1])
        put(st.heading, head)
        put(st.speed, speed)
        for f in (st.accel, st.prev_accel, st.steer, st.lateral, st.heading_err, st.wait, st.odometer):
            put(f, 0.0)
        put(st.route, route)
        put(st.prev_route, route)
        put(st.s, s0)
        put(st.start_s, s0)
        put(st.goal_s, goal if goal is not None else routes.arrive_s[route])
        put(st.vid, new_ids[w, j])
        put(st.age, 0)
        put(st.v0, v0)
        put(st.time_wanted, time_wanted)
        put(st.crashed, False)
        put(st.alive, True)
        if phases:
            self._lane_change_phases(mask)
        self._zero_control(mask)
        return mask

    def spawn_learned(self, mask: torch.Tensor, candidates: int = SPAWN_CANDIDATES, dense: bool | None = None) -> None:
        """Place new learned cars into the learned slots ``mask [W, L]``.

        Simultaneous spawns in one world draw from disjoint spawn cells (so they never overlap each
        other); each slot tries ``candidates`` cells and takes the first one clear of the cars
        already on the road: no car within 10 m, none on its path from 12 m (plus 1.5 s of closing
        speed) behind to ``max(14 m, 5 m + 1 s x entry speed)`` ahead. When none is clear the
        candidate with the most room is used (counted in ``stats["spawn_conflicts"]``).
        :meth:`reset` places the learned slots one after the other, each trying every cell.

        Eager, the checks run on the slots in ``mask`` only; with ``compile`` and at most
        :data:`DENSE_SPAWN_ROWS` learned slots (or ``dense=True``), on every learned slot (fixed
        shapes, one compiled graph) with the eager engine's random numbers: the same cars. With
        ``compile`` and more learned slots, up to :data:`SPAWN_BUCKET_ROWS` respawning slots are
        checked in one compiled graph of that many rows (:meth:`_spawn_learned_bucket`), more
        eagerly. Reset's placements run eager (another candidate count would compile a second graph).
        """
        n_p = int(mask.sum())
        if n_p == 0:
            return
        n_c, w_n, n_l = self.scenario.learned_cells.shape[0], self.num_worlds, self.num_learned
        perm_u = self._rand(w_n, n_c)
        bucket = dense is None and n_p <= self._bucket_rows()  # (0 rows: no bucket graph)
        if dense is None:
            dense = self._dense_learned_spawns()
        if bucket:
            conflicts = self._spawn_learned_bucket(mask, perm_u, candidates, n_p)
        elif dense:
            # The eager draws ([spawns, candidates] each), placed at the rows of their slots.
            flat = mask.reshape(-1)
            u = torch.zeros(2, w_n * n_l, candidates, device=self.device)
            u[0, flat] = self._rand(n_p, candidates)
            u[1, flat] = self._rand(n_p, candidates)
            conflicts = self._spawn_learned_all(mask, perm_u, u)
            self._lane_change_phases(mask)
        else:
            w_idx, l_idx = mask.nonzero(as_tuple=True)
            u_s0 = self._rand(len(w_idx), candidates)
            conflicts = self._spawn_learned_rows(mask, w_idx, l_idx, perm_u, u_s0, self._rand(*u_s0.shape), True)
        self.stats["spawn_conflicts"] += int(conflicts)

    def _bucket_rows(self) -> int:
        """Rows of the compiled respawn graph over the respawning slots (0: none; compiled
        engines with more than :data:`DENSE_SPAWN_ROWS` learned slots)."""
        rows = self.num_worlds * self.num_learned
        if not self.cfg.compile or rows <= DENSE_SPAWN_ROWS:
            return 0
        return min(SPAWN_BUCKET_ROWS, rows)

    def _spawn_learned_bucket(self, mask: torch.Tensor, perm_u: torch.Tensor, cands: int, n_p: int) -> torch.Tensor:
        """:meth:`_spawn_learned_rows` on :meth:`_bucket_rows` distinct learned slots: the
        ``n_p`` slots of ``mask`` first (in the eager engine's order, with its random numbers for
        ``cands`` candidates each),
        then slots outside it (computed and dropped: their rows write nothing, as in the graph
        over every slot). Compiled with ``compile``; the same cars as eager."""
        rows = self._bucket_rows()
        flat = mask.reshape(-1)
        order = flagged_first(flat)[:rows]
        n_l = self.num_learned
        u = torch.zeros(2, rows, cands, device=self.device)
        u[0, :n_p] = self._rand(n_p, cands)
        u[1, :n_p] = self._rand(n_p, cands)
        rows_fn = self._spawn_learned_dense if self.cfg.compile else self._spawn_learned_rows
        conflicts = rows_fn(mask, order // n_l, order % n_l, perm_u, u[0], u[1], False)
        self._lane_change_phases(mask)
        return conflicts

    def _dense_learned_spawns(self) -> bool:
        """Respawns run as the compiled graph over every learned slot: ``compile`` and at most
        :data:`DENSE_SPAWN_ROWS` learned slots."""
        return self.cfg.compile and self.num_worlds * self.num_learned <= DENSE_SPAWN_ROWS

    def _lane_change_phases(self, mask: torch.Tensor) -> None:
        """Random phases of the lane-change timers of the new cars in ``mask`` (``[W, V]``, or the
        learned slots' ``[W, L]``), so that neighbours do not decide in lockstep. None without lane
        changes (no lane neighbours, as at the intersection): the timers are never read there, and
        the draw of ``[W, V]`` numbers, eager in every step that places a car, is saved."""
        if self.scenario.lane_neighbors is None:
            return
        if mask.shape[1] < self.num_slots:  # the learned slots' mask
            mask = torch.nn.functional.pad(mask, (0, self.num_slots - mask.shape[1]))
        phase = self._rand(*mask.shape) * self.params.lane_change_delay
        self.state.lc_timer.copy_(torch.where(mask, phase, self.state.lc_timer))

    def _spawn_learned_all(self, mask: torch.Tensor, perm_u: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """:meth:`_spawn_learned_rows` on every learned slot (compiled with ``compile``; the
        caller draws the lane-change phases)."""
        rows = torch.arange(self.num_worlds * self.num_learned, device=self.device)
        w_idx, l_idx = rows // self.num_learned, rows % self.num_learned
        rows_fn = self._spawn_learned_dense if self.cfg.compile else self._spawn_learned_rows
        return rows_fn(mask, w_idx, l_idx, perm_u, u[0], u[1], False)

    def _precompile_spawns(self) -> None:
        """``compile``: build the spawn graphs now (with nothing to place: no state changes), not
        at the first arrival or respawn, which would take seconds inside some later step (the step's
        own graphs compile at the first reset and step)."""
        w_n, n_l, v_n = self.num_worlds, self.num_learned, self.num_slots
        if n_l and self._dense_learned_spawns():
            mask = torch.zeros(w_n, n_l, dtype=torch.bool, device=self.device)
            n_c = self.scenario.learned_cells.shape[0]
            perm_u = torch.zeros(w_n, n_c, device=self.device)
            u = torch.zeros(2, w_n * n_l, SPAWN_CANDIDATES, device=self.device)
            self._spawn_learned_all(mask, perm_u, u)
        elif n_l and self._bucket_rows():
            mask = torch.zeros(w_n, n_l, dtype=torch.bool, device=self.device)
            perm_u = torch.zeros(w_n, self.scenario.learned_cells.shape[0], device=self.device)
            state = self.gen.get_state()
            self._spawn_learned_bucket(mask, perm_u, SPAWN_CANDIDATES, 0)
            self.gen.set_state(state)  # (its lane-change phases drew numbers: nothing was placed)
        if v_n > n_l and self.cfg.traffic_density > 0:
            e_n = self.scenario.entry_routes.shape[0]
            u = torch.zeros(4, w_n, e_n, device=self.device)
            arrive = torch.zeros(w_n, e_n, dtype=torch.bool, device=self.device)
            self._spawn_scripted_rows(torch.arange(w_n, device=self.device), arrive, u, dense=True)
            if w_n > ARRIVAL_BUCKET_WORLDS:
                b = ARRIVAL_BUCKET_WORLDS
                self._spawn_scripted_rows(torch.arange(b, device=self.device), arrive[:b], u[:, :b], dense=True)

    def _spawn_learned_rows(
        self,
        mask: torch.Tensor,
        w_idx: torch.Tensor,
        l_idx: torch.Tensor,
        perm_u: torch.Tensor,
        u_s0: torch.Tensor,
        u_pick: torch.Tensor,
        phases: bool,
    ) -> torch.Tensor:
        """:meth:`spawn_learned` on the rows ``(w_idx, l_idx)`` (the slots of ``mask``, or every
        learned slot: rows outside ``mask`` are computed and dropped). ``perm_u [W, C]`` and
        ``u_s0``/``u_pick [P, M]`` are its random numbers; ``phases`` as in :meth:`_place_rows`.
        Returns the number of spawns without a clear candidate."""
        st, routes, sd = self.state, self.routes, self.scenario
        n_c = sd.learned_cells.shape[0]
        perm = torch.argsort(perm_u[w_idx], dim=1)  # [P, C] (the rows' worlds only: the same orders)
        rank = (torch.cumsum(mask.long(), 1) - 1)[w_idx, l_idx]
        n_sp = mask.long().sum(1)[w_idx]
        m = torch.arange(u_s0.shape[1], device=self.device)
        c_idx = rank.unsqueeze(1) + n_sp.unsqueeze(1) * m  # [P, M]
        c_ok = c_idx < n_c
        cell = perm.gather(1, c_idx.clamp(0, n_c - 1))
        info = sd.learned_cells[cell]  # [P, M, 3]
        entry = info[..., 0].long()
        s0 = info[..., 1] + (info[..., 2] - info[..., 1]) * u_s0
        cnt = self._learned_count[entry]
        pick = (u_pick * cnt).long().clamp(max=sd.learned_routes.shape[1] - 1)
        route = sd.learned_routes[entry, pick]
        # Clearance against the cars on the road (excluding the slots being refilled).
        sub = _select_worlds(st, w_idx)
        sub.alive[torch.arange(len(w_idx), device=self.device), l_idx] = False
        s_j = path_positions(sub, routes, route)  # [P, M, V]
        gap = s_j - s0.unsqueeze(-1)
        # A car behind needs room to brake from its speed down to the new car's (which enters at
        # 0.7 of the speed limit, or its leader's speed).
        v_new = 0.7 * routes.gather(routes.speed_limit, route, routes.point_index(s0)).unsqueeze(-1)
        closing = (sub.speed.unsqueeze(1) - v_new).clamp(min=0.0)
        alive = sub.alive.unsqueeze(1)
        on_path = alive & ~torch.isnan(gap)
        # Room on the path: behind 12 m (plus 1.5 s of closing speed); ahead 14 m, or 1 s at the
        # entry speed plus a car length where that is more (the highway's 21 m/s). The same 1 s
        # behind doubled the spawn conflicts in dense highway traffic (and the collisions after them).
        room_ahead = (5.0 + v_new).clamp(min=14.0)
        blocked = on_path & (gap > -(12.0 + 1.5 * closing)) & (gap < room_ahead)
        pos, _ = routes.sample(route, s0)
        dx = sub.x.unsqueeze(1) - pos[..., 0:1]
        dy = sub.y.unsqueeze(1) - pos[..., 1:2]
        dist2 = torch.where(alive, dx * dx + dy * dy, float("inf"))
        blocked |= dist2 < 10.0**2
        clear = ~blocked.any(-1) & c_ok
        # When no candidate is clear, take the one whose nearest car is farthest away.
        room = torch.where(c_ok, dist2.amin(-1), -1.0)
        first = torch.where(clear.any(1), clear.float().argmax(1), room.argmax(1))
        conflicts = (~clear.any(1) & mask[w_idx, l_idx]).sum()
        sel = first.unsqueeze(1)
        route_p, s0_p = route.gather(1, sel).squeeze(1), s0.gather(1, sel).squeeze(1)
        ahead = torch.where(alive & ~torch.isnan(gap) & (gap > 0), gap, torch.full_like(gap, 1e6))
        d_lead, j_lead = ahead.gather(1, sel.unsqueeze(-1).expand(-1, 1, ahead.shape[-1])).squeeze(1).min(-1)
        v_lead = sub.speed.gather(1, j_lead.unsqueeze(1)).squeeze(1)
        v_lim = routes.gather(routes.speed_limit, route_p, routes.point_index(s0_p))
        speed = torch.where(d_lead < 40.0, torch.minimum(v_lead, 0.7 * v_lim), 0.7 * v_lim)
        goal = routes.arrive_s[route_p] if sd.trip_length is None else s0_p + sd.trip_length
        ones = torch.ones_like(s0_p)
        self._place_rows(
            w_idx, l_idx, mask[w_idx, l_idx], route_p, s0_p, speed, ones, ones * TIME_WANTED, goal, phases=phases
        )
        return conflicts

    # ------------------------------------------------------------------ observation
    def observe(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(obs [W, L, F], raw [W, L, F], critic_extra [W, L, C], neighbor_ids [W, L, K])``:
        ``obs`` and ``critic_extra`` are views of one buffer (:meth:`observe_joint`)."""
        joint, raw, ids = self.observe_joint()
        n = self.observer.spec.size
        return joint[..., :n], raw, joint[..., n:], ids

    def observe_joint(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(critic [W, L, F + C], raw [W, L, F], neighbor_ids [W, L, K])``: the critic input is the
        normalised observation (``[..., :F]``) followed by the privileged features."""
        stop = self.routes.stop_s[self.state.route]
        return self.observer.observe(self.state, self.must_yield, stop)
