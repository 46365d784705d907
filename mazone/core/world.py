"""The batched world: ``W`` independent worlds of ``V`` vehicle slots stepped together.

One :meth:`World.step` runs, for every world and vehicle at once: the scripted controllers (for
every slot; the learned slots' commands then replace theirs through one masked merge), the
kinematic bicycle model, projection onto the routes, lane changes, collisions, events, reward terms,
despawn and spawn. The world owns its random generator; front-ends own episode bookkeeping.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import torch

from mazone.accel import select_pair_ops
from mazone.core.args import check_num_worlds, check_seed, resolve_device
from mazone.core.compile import CompileError, compile_fn, is_compile_failure, raise_recompile_limits
from mazone.core.config import ScenarioConfig
from mazone.core.control.idm import IDMParams
from mazone.core.control.mobil import mobil
from mazone.core.control.scripted import Control, ScriptedController
from mazone.core.dynamics import bicycle_step, clip_acceleration
from mazone.core.geometry.road import wrap_to_pi
from mazone.core.kpi import KpiTracker
from mazone.core.neighbors import Neighbors, smallest_for
from mazone.core.observation.observer import CompiledObserver, Observer, make_spec
from mazone.core.outcome import StepResult, learned_outcome, scripted_leaving
from mazone.core.rewards.base import base_terms
from mazone.core.rewards.presets import combine, resolve_weights
from mazone.core.scenario import ScenarioDef
from mazone.core.spawn import WARMUP_ARRIVAL_RATE, Spawner
from mazone.core.state import VehicleState

ACCEL_RANGE = (-5.0, 5.0)
"""Physical acceleration of a continuous action of -1 / +1 [m/s^2] (highway-env ``ContinuousAction``)."""
STEER_RANGE = (-math.pi / 4, math.pi / 4)
"""Physical steering of a continuous action of -1 / +1 [rad] (highway-env ``ContinuousAction``)."""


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


class World:
    """``num_worlds`` worlds of ``cfg.num_learned`` learned and ``cfg.num_scripted`` scripted slots.

    Args:
        cfg: validated scenario config.
        num_worlds: number of independent worlds ``W``.
        device: torch device.
        seed: seed of the world's random generator.
        scenario: the compiled scenario of ``cfg`` (:func:`mazone.scenarios.registry.build_scenario`),
            on any device.
    """

    state_fields: ClassVar[tuple[str, ...]] = (
        "state",
        "ctl",
        "nb",
        "next_vid",
        "must_yield",
        "hit",
        "stats",
        "gen",
        "_tick",
        "_lc_phase",
    )
    """The world's state (:mod:`mazone.core.snapshot`): the cars (:attr:`state`), the scripted
    commands of the next step (``ctl``) and the control neighbour lists they were computed from
    (``nb``), each world's next vehicle id (``next_vid [W]``), the right-of-way decision
    (``must_yield [W, V]``), the last step's overlaps (``hit [W, V]``), the counters ``stats``, the
    random generator ``gen``, the step count ``_tick`` and each world's lane-change phase
    (``_lc_phase [W]``, the step offset of its MOBIL decisions). Everything else is derived from
    the config and the scenario."""

    def __init__(
        self,
        cfg: ScenarioConfig,
        num_worlds: int,
        device: str | torch.device = "cpu",
        seed: int = 0,
        *,
        scenario: ScenarioDef,
    ) -> None:
        seed = check_seed(seed)
        num_worlds = check_num_worlds(num_worlds)
        self.cfg = cfg
        self.device = resolve_device(device)
        self.num_worlds = num_worlds
        self.num_learned = cfg.num_learned
        self.num_slots = cfg.num_learned + cfg.num_scripted
        if self.num_slots < 1:
            raise ValueError("num_learned + num_scripted must be >= 1")
        if scenario.name != cfg.scenario:
            raise ValueError(f"scenario {scenario.name!r} does not match the config's scenario {cfg.scenario!r}")
        self.scenario = scenario.to(self.device)
        self.routes = self.scenario.routes
        self.params = IDMParams()
        self.dt = float(cfg.dt)
        self.weights = resolve_weights(cfg.reward)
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
        self.spawner = Spawner(self)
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
        else:
            self._build_compiled()
        self.apply_rules()

    def _build_compiled(self) -> None:
        """``compile``: the graphs, built now: a machine without a working C++ compiler fails here."""
        try:
            self._compile()
            self._refresh_control()
            self.spawner.compile(compile_fn)
        except Exception as exc:  # dynamo / inductor wrap the cause in their own exception types
            if not is_compile_failure(exc):
                raise
            lines = str(exc).strip().splitlines()
            raise CompileError(
                f"compile=True: torch.compile could not build the engine ({type(exc).__name__}"
                f"{': ' + lines[0] if lines else ''}). Inductor needs a working C++ compiler; "
                "without one, run the eager engine: compile=False (mazone train: --no-compile)"
            ) from exc

    def apply_rules(self) -> None:
        """The scenario's own rules (:class:`mazone.core.scenario.ScenarioRule`) on the scripted
        commands just computed."""
        for rule in self.scenario.rules:
            self.ctl.accel, hold = rule.apply(self.state, self.routes, self.params, self.ctl.accel, self.dt)
            self.must_yield = self.must_yield | hold
            self.ctl.must_yield = self.must_yield

    def _compile(self) -> None:
        """``compile``: the step up to the spawns (:meth:`_core`: dynamics with the route
        projection, lane changes, collisions, outcome, the next scripted commands) and the
        observation become inductor graphs; the parts are compiled on their own too, for the
        eager callers (reset's warm-up, spawns). Their inputs keep fixed shapes, so each compiles
        once per world. The compiled functions are instance attributes, which the engine's
        ``state_dict`` skips (they hold no state)."""
        raise_recompile_limits()
        self.scripted_control = compile_fn(self.scripted_control)  # type: ignore[method-assign]
        self.observer.observe = compile_fn(self.observer.observe)  # type: ignore[method-assign]
        self._move = compile_fn(self._move)  # type: ignore[method-assign]
        self._learned_lanes = compile_fn(self._learned_lanes)  # type: ignore[method-assign]
        self._outcome = compile_fn(self._outcome)  # type: ignore[method-assign]
        self._core = compile_fn(self._core)  # type: ignore[method-assign]

    # ------------------------------------------------------------------ random helpers
    def _rand(self, *shape: int) -> torch.Tensor:
        return torch.rand(*shape, generator=self.gen, device=self.device)

    # ------------------------------------------------------------------ reset
    def reset(self, seed: int | None = None, warmup_s: float | None = None, spawn_learned: bool = True) -> None:
        """Empty the worlds, let scripted traffic flow in for ``warmup_s`` [s] (None: the config's
        ``warmup_s``), place learned cars."""
        seed = check_seed(seed)
        if warmup_s is None:
            warmup_s = self.cfg.warmup_s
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
            self.spawner.scripted(rate=WARMUP_ARRIVAL_RATE)
        if spawn_learned:
            self.spawner.learned_at_reset()
        self._refresh_control()
        self.apply_rules()

    # ------------------------------------------------------------------ control
    def scripted_control(self) -> Control:
        """Scripted commands for every slot in the current state (learned slots included).

        Also refreshes :attr:`must_yield` (the right-of-way decision, observed by learned cars)
        and :attr:`nb` (the control neighbour lists, which the collision test reuses)."""
        ctl, self.nb = self.controller(self.state, self.must_yield, self.params, self.dt)
        self.must_yield = ctl.must_yield
        return ctl

    def set_params(self, params: IDMParams) -> None:
        """New parameters of the scripted controllers: the next step's commands are computed again
        with them (and the scenario's rules applied)."""
        self.params = params
        self._refresh_control()
        self.apply_rules()

    def _refresh_control(self) -> None:
        """Compute the scripted commands for the next step on the current state."""
        self.ctl = self.scripted_control()

    def zero_control(self, mask: torch.Tensor) -> None:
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
        kpi: KpiTracker | None = None,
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

    def step(self, accel: torch.Tensor, steer: torch.Tensor, kpi: KpiTracker | None = None) -> StepResult:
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
        self.spawner.scripted()
        self.apply_rules()
        return result

    def _outcome(self, s_before: torch.Tensor, hit: torch.Tensor) -> tuple[dict[str, Any], torch.Tensor]:
        """Events, reward terms and reward of the learned slots (the :class:`StepResult` fields);
        removes finished cars (learned: their event; scripted: crashed or past their route end).
        Also returns the step's counts of scripted collisions, exits and exits within 60 s."""
        st, n_l = self.state, self.num_learned
        sl = slice(0, n_l)
        out = learned_outcome(st, n_l, hit, self.scenario.off_road_lateral, self.cfg.max_steps)
        terms = base_terms(st, n_l, s_before, out, self.dt)
        fields = {
            "event": out.event,
            "terms": terms,
            "reward": combine(terms, self.weights),
            "terminated": out.terminated,
            "truncated": out.truncated,
            "episode_length": st.age[:, sl].clone(),
            "vid": st.vid[:, sl].clone(),
            "speed": st.speed[:, sl].clone(),
        }
        leaving, counts = scripted_leaving(st, self.routes, hit, self.dt)
        st.alive.copy_(st.alive & ~leaving)
        st.alive[:, sl] &= ~(out.terminated | out.truncated)
        return fields, counts

    def spawn_learned(self, mask: torch.Tensor) -> None:
        """New learned cars in the learned slots ``mask [W, L]`` (:meth:`mazone.core.spawn.Spawner.learned`)."""
        self.spawner.learned(mask)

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
