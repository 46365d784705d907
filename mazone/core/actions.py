"""Action spaces of the learned cars (``action_type``), each mapped to physical commands in batch.

Every action type is an :class:`ActionAdapter`: it owns the gymnasium space of one agent,
validates a batch of actions (``ValueError`` for a wrong shape, an index out of range or NaN/inf),
and turns it into ``(accel [W, L] m/s^2, steer [W, L] rad)`` for :meth:`mazone.core.world.World.step`.

| ``action_type`` | space | meaning |
|---|---|---|
| ``continuous`` | ``Box(-1, 1, (2,))`` | [acceleration, steering] x [5 m/s^2, pi/4 rad] (highway-env) |
| ``steer_gas_brake`` | ``Box([-1, 0, 0], [1, 1, 1])`` | CarIntersect: steer x pi/4 rad, gas x 5, brake x 8 m/s^2 |
| ``discrete5`` | ``Discrete(5)`` | CarIntersect Table 2: noop, left (-0.6), right (0.6), gas (0.9), brake (1.0) |
| ``discrete36`` | ``Discrete(36)`` | CARLA Algorithm 1: steering ``[-0.9 .. 0.9][a // 4]``, throttle ``[a % 4]`` |
| ``meta`` | ``Discrete(5)`` | highway-env ``DiscreteMetaAction``: LANE_LEFT, IDLE, LANE_RIGHT, FASTER, SLOWER |
| ``acc`` | ``Box(-1, 1, (1,))`` | highway paper's ACC agent: acceleration x 5 m/s^2, the lane controller steers |
| ``maneuver`` | ``Discrete(6)`` + mask | highway paper's Maneuver agent (see :class:`ManeuverActions`) |

Steering is positive to the right (``y`` down, highway-env's frame). The lane and speed
controllers of ``meta``, ``acc`` and ``maneuver`` are the scripted cars' own
(:func:`mazone.core.control.steering.steering_control`, IDM); per-slot controller state (target lane, target
speed, current maneuver) is reset whenever a new car enters a slot.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import replace
from typing import Any

import gymnasium
import numpy as np
import torch

from mazone.core import rss
from mazone.core.control.idm import idm_free, idm_interaction
from mazone.core.control.mobil import mobil
from mazone.core.control.steering import steering_control
from mazone.core.state import VehicleState
from mazone.core.tensor_ops import INF

ACCEL_MAX = 5.0
"""Acceleration of a full continuous / gas / throttle command [m/s^2] (highway-env ``ContinuousAction``)."""
BRAKE_MAX = 8.0
"""Deceleration of a full brake command [m/s^2] (the scripted cars' ``brake_max``)."""
STEER_MAX = math.pi / 4
"""Steering angle of a full steering command [rad] (highway-env ``ContinuousAction``)."""
COAST_DECEL = 1.0
"""discrete36 only: deceleration at zero throttle [m/s^2] (CARLA's engine braking; Algorithm 1 has no brake)."""
DISCRETE5 = ((0.0, 0.0, 0.0), (-0.6, 0.0, 0.0), (0.6, 0.0, 0.0), (0.0, 0.9, 0.0), (0.0, 0.0, 1.0))
"""CarIntersect Table 2: (steer, gas, brake) of noop, left steer, right steer, gas, brake."""
DISCRETE5_NAMES = ("noop", "left", "right", "gas", "brake")
CARLA_STEER = (-0.9, -0.25, -0.1, -0.05, 0.0, 0.05, 0.1, 0.25, 0.9)
"""CARLA Algorithm 1 steering values (``action // 4``)."""
CARLA_THROTTLE = (0.0, 0.3, 0.7, 1.0)
"""CARLA Algorithm 1 throttle values (``action % 4``)."""
META_NAMES = ("LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER")
"""highway-env ``DiscreteMetaAction.ACTIONS_ALL`` order."""
META_SPEED_FRACTIONS = {"highway": (2 / 3, 5 / 6, 1.0), "intersection": (0.0, 0.45, 0.9)}
"""Target speeds of ``meta`` as fractions of the scenario's top speed limit: highway-env's
``[20, 25, 30]`` m/s on a 30 m/s highway and ``[0, 4.5, 9]`` m/s at its 10 m/s intersection."""
META_EXPERT_HORIZON = 2.0
"""``meta`` expert: horizon [s] of the scripted acceleration that sets its target speed."""
META_KP = 1 / 0.6
"""Speed-control gain [1/s] (highway-env ``ControlledVehicle.KP_A``)."""
MANEUVER_NAMES = (
    "follow_lane",
    "prepare_lane_change_left",
    "prepare_lane_change_right",
    "lane_change_left",
    "lane_change_right",
    "abort",
)
"""The highway paper's Maneuver agent actions (index order)."""


def learned_view(st: VehicleState, num_learned: int) -> VehicleState:
    """The learned slots of ``st`` as a ``[W, L]`` state (views, no copies)."""
    return VehicleState(**{k: v[:, :num_learned] for k, v in vars(st).items()})


def action_array(action: Any, agent: str) -> np.ndarray:
    """One PettingZoo agent's action (a number, list, numpy array or torch tensor) as a numpy
    array; ``ValueError`` naming the agent for ``None``, a meta tensor or a ragged list."""
    if isinstance(action, torch.Tensor):
        if action.is_meta:
            raise ValueError(f"action of {agent} is a meta tensor (it holds no values)")
        action = action.detach().cpu()
        if action.dtype.is_floating_point and action.dtype not in (torch.float32, torch.float64):
            action = action.float()  # numpy has no bfloat16 / float8 (float16 is exact in float32)
        action = action.numpy()
    if action is None:
        raise ValueError(f"action of {agent} is None")
    try:
        return np.asarray(action)
    except ValueError as exc:  # a ragged nested list
        raise ValueError(f"action of {agent} is not an array: {exc}") from None


class ActionAdapter:
    """Base class: a continuous ``Box`` action of ``dim`` entries in ``[low, high]``."""

    name = ""
    discrete = False

    def __init__(self, world: Any) -> None:
        self.world = world
        self.num_learned = world.num_learned
        self.device = world.device
        self.space = self._make_space()
        self.num_actions: int | None = int(self.space.n) if self.discrete else None  # type: ignore[attr-defined]
        self.action_dim = 1 if self.discrete else int(self.space.shape[0])
        self.vid = torch.full((world.num_worlds, world.num_learned), -2, dtype=torch.long, device=self.device)
        self.last = torch.zeros(world.num_worlds, world.num_learned, device=self.device)
        """``[W, L]`` the previous action of each car (discrete index, or its first component)."""
        self.changed = torch.zeros(world.num_worlds, world.num_learned, dtype=torch.bool, device=self.device)
        """``[W, L]`` the last action differs from the one before (maneuver-change reward term)."""
        self._cache: dict[str, Any] = {}
        """Transient (not engine state): whether the clipping warning was given, the Box bounds."""

    def _bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The Box's ``(low, high)`` as tensors on the engine's device (cached)."""
        if "bounds" not in self._cache:
            space = self.space
            self._cache["bounds"] = (
                torch.as_tensor(space.low, device=self.device),  # type: ignore[attr-defined]
                torch.as_tensor(space.high, device=self.device),  # type: ignore[attr-defined]
            )
        return self._cache["bounds"]

    def _warn_clipped(self, where: str, stacklevel: int = 4) -> None:
        """Values outside the Box are clipped, as highway-env's ``ContinuousAction`` does; the
        first time an env sees one it says so (a policy whose raw outputs are meant to be in range
        would otherwise drive clipped without a sign)."""
        if self._cache.get("clip_warned"):
            return
        self._cache["clip_warned"] = True
        low, high = self.space.low.tolist(), self.space.high.tolist()  # type: ignore[attr-defined]
        warnings.warn(
            f"{where} outside the action space's bounds {low} .. {high}: clipped to them, as highway-env "
            "does (shown once per env; clip the actions yourself to silence it)",
            UserWarning,
            stacklevel=stacklevel,
        )

    def _make_space(self) -> gymnasium.Space:
        raise NotImplementedError

    def command_features(self) -> list[tuple[str, float, float]]:
        """Features ``(name, raw low, raw high)`` of the adapter's internal command state that the
        observation appends as its ``"command"`` group (none for stateless action types)."""
        return []

    def command_state(self) -> torch.Tensor | None:
        """``[W, L, len(command_features())]`` raw values of :meth:`command_features`, or ``None``."""
        return None

    # ------------------------------------------------------------------ validation
    def check_batch(self, actions: Any, rows: int) -> torch.Tensor:
        """Validate a VectorEnv batch; returns ``[rows, dim]`` float or ``[rows]`` long on the device."""
        if not isinstance(actions, torch.Tensor):
            raise ValueError(f"actions must be a torch.Tensor, got {type(actions).__name__}")
        if actions.layout != torch.strided or actions.is_meta:
            raise ValueError(
                f"actions must be a dense tensor with data, got layout {actions.layout}, device {actions.device}"
            )
        actions = actions.detach()  # the engine is not differentiable (a graph would leak into the state)
        if actions.is_floating_point() and actions.dtype not in (
            torch.float16,
            torch.bfloat16,
            torch.float32,
            torch.float64,
        ):
            actions = actions.float()  # float8 formats have few ops; their values are exact in float32
        if self.discrete:
            a = actions.reshape(rows) if tuple(actions.shape) in ((rows,), (rows, 1)) else None
            if a is None:
                raise ValueError(
                    f"{self.name} actions must have shape ({rows},) or ({rows}, 1), got {tuple(actions.shape)}"
                )
            if a.is_floating_point():
                if not bool(torch.isfinite(a).all()) or not bool((a == a.round()).all()):
                    raise ValueError(f"{self.name} actions must be integer indices (got non-integer or NaN values)")
            elif a.dtype == torch.bool or a.is_complex():
                raise ValueError(f"{self.name} actions must be an integer tensor (got {a.dtype})")
            a = a.to(self.device, torch.long)
            bad = (a < 0) | (a >= self.num_actions)
            if bool(bad.any()):
                rows_bad = bad.nonzero().flatten()[:5].tolist()
                raise ValueError(
                    f"{self.name} action index out of range [0, {self.num_actions - 1}] in rows {rows_bad}"
                )
            return a
        if tuple(actions.shape) != (rows, self.action_dim):
            raise ValueError(f"actions must have shape ({rows}, {self.action_dim}), got {tuple(actions.shape)}")
        if actions.dtype == torch.bool or actions.is_complex():
            raise ValueError(f"{self.name} actions must be a real-valued tensor (got {actions.dtype})")
        a = actions.to(self.device, torch.float32)
        low, high = self._bounds()
        if self._cache.get("clip_warned"):
            finite, outside = bool(torch.isfinite(a).all()), False
        else:  # one host sync for both
            finite, outside = torch.stack([torch.isfinite(a).all(), ((a < low) | (a > high)).any()]).tolist()
        if not finite:  # after the cast: 1e300 in float64 is inf in float32
            bad = (~torch.isfinite(a)).any(-1).nonzero().flatten()[:5].tolist()
            raise ValueError(f"actions contain NaN or inf (or values beyond float32) in rows {bad}")
        if outside:
            rows_out = ((a < low) | (a > high)).any(-1).nonzero().flatten()[:5].tolist()
            self._warn_clipped(f"actions of rows {rows_out} are")
        return a

    def check_single(self, action: Any, agent: str) -> np.ndarray:
        """Validate one PettingZoo agent's action; returns a float array ``[dim]`` or an int64 ``[1]``."""
        a = action_array(action, agent)
        if self.discrete:
            if a.size != 1 or a.ndim > 1:
                raise ValueError(f"action of {agent} must be one integer in [0, {self.num_actions - 1}], got {a!r}")
            v = a.reshape(()).item()
            if isinstance(v, float) and (not math.isfinite(v) or not float(v).is_integer()):
                raise ValueError(f"action of {agent} must be an integer index, got {v!r}")
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not 0 <= int(v) < self.num_actions:  # type: ignore[operator]
                raise ValueError(f"action of {agent} = {v!r} is out of range [0, {self.num_actions - 1}]")
            return np.array([int(v)], dtype=np.int64)
        if a.dtype.kind not in "iuf":
            raise ValueError(f"action of {agent} must be real numbers, got {a!r} (dtype {a.dtype})")
        if a.shape != (self.action_dim,):
            raise ValueError(f"action of {agent} must have shape ({self.action_dim},), got {a.shape}")
        with np.errstate(over="ignore"):
            f = a.astype(np.float32)
        if not np.isfinite(f).all():  # after the cast: 1e300 is inf in float32
            raise ValueError(f"action of {agent} contains NaN or inf (or values beyond float32): {a.tolist()}")
        if not self._cache.get("clip_warned") and ((f < self.space.low) | (f > self.space.high)).any():  # type: ignore[attr-defined]
            self._warn_clipped(f"action of {agent} = {a.tolist()} is", stacklevel=5)
        return f

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget every car (call after the world was reset)."""
        self.vid.fill_(-2)
        self.sync()

    def sync(self) -> torch.Tensor:
        """Detect cars that entered since the last call; returns their mask ``[W, L]``."""
        vid = self.world.state.vid[:, : self.num_learned]
        new = vid != self.vid
        if bool(new.any()):
            self.vid.copy_(vid)
            self.last.masked_fill_(new, self._initial_last())
            self.changed &= ~new
            self._on_new(new)
        return new

    def _initial_last(self) -> float:
        return 0.0

    def _on_new(self, new: torch.Tensor) -> None:
        """Reset the per-slot controller state of the new cars ``new [W, L]``."""

    def action_mask(self) -> torch.Tensor | None:
        """``[W, L, n]`` allowed actions (``None``: every action is always allowed)."""
        return None

    # ------------------------------------------------------------------ commands
    def command(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``actions [W, L, dim]`` (float) or ``[W, L]`` (long) -> ``(accel, steer)`` ``[W, L]``."""
        self.sync()
        accel, steer = self._command(actions)
        first = actions[..., 0].float() if not self.discrete else actions.float()
        self.changed = first != self.last
        self.last = first.clone()
        return accel, steer

    def _command(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError

    def lane_steer(self, target_route: torch.Tensor) -> torch.Tensor:
        """Steering [rad] of the scripted lane controller towards the centreline of ``target_route [W, L]``."""
        w = self.world
        sub = learned_view(w.state, self.num_learned)
        pos, head = w.routes.sample(target_route, sub.s)
        lat = -(sub.x - pos[..., 0]) * torch.sin(head) + (sub.y - pos[..., 1]) * torch.cos(head)
        return steering_control(replace(sub, route=target_route), w.routes, lat, w.params)


class ContinuousActions(ActionAdapter):
    """``[acceleration, steering]`` in ``[-1, 1]`` (clipped), x ``[5 m/s^2, pi/4 rad]``."""

    name = "continuous"

    def _make_space(self) -> gymnasium.Space:
        return gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def _command(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        a = actions.clamp(-1.0, 1.0)
        return a[..., 0] * ACCEL_MAX, a[..., 1] * STEER_MAX


def _pedals(steer: torch.Tensor, gas: torch.Tensor, brake: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    return gas * ACCEL_MAX - brake * BRAKE_MAX, steer * STEER_MAX


class SteerGasBrakeActions(ActionAdapter):
    """CarIntersect's continuous control: steering in [-1, 1], gas and brake in [0, 1] (clipped)."""

    name = "steer_gas_brake"

    def _make_space(self) -> gymnasium.Space:
        return gymnasium.spaces.Box(np.array([-1, 0, 0], np.float32), np.array([1, 1, 1], np.float32), dtype=np.float32)

    def _command(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return _pedals(actions[..., 0].clamp(-1, 1), actions[..., 1].clamp(0, 1), actions[..., 2].clamp(0, 1))


class Discrete5Actions(ActionAdapter):
    """CarIntersect Table 2 (the Rainbow agent's discretisation of steer / gas / brake)."""

    name = "discrete5"
    discrete = True

    def __init__(self, world: Any) -> None:
        super().__init__(world)
        self.table = torch.tensor(DISCRETE5, dtype=torch.float32, device=self.device)

    def _make_space(self) -> gymnasium.Space:
        return gymnasium.spaces.Discrete(5)

    def _command(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        sgb = self.table[actions]
        return _pedals(sgb[..., 0], sgb[..., 1], sgb[..., 2])


class Discrete36Actions(ActionAdapter):
    """CARLA Algorithm 1: ``steering = CARLA_STEER[a // 4]``, ``throttle = CARLA_THROTTLE[a % 4]``."""

    name = "discrete36"
    discrete = True

    def __init__(self, world: Any) -> None:
        super().__init__(world)
        self.steer_values = torch.tensor(CARLA_STEER, dtype=torch.float32, device=self.device)
        self.throttle_values = torch.tensor(CARLA_THROTTLE, dtype=torch.float32, device=self.device)

    def _make_space(self) -> gymnasium.Space:
        return gymnasium.spaces.Discrete(36)

    def _command(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        steer = self.steer_values[actions // 4]
        throttle = self.throttle_values[actions % 4]
        accel = torch.where(throttle > 0, throttle * ACCEL_MAX, -COAST_DECEL)
        # Coasting never reverses the car.
        accel = torch.maximum(accel, -self.world.state.speed[:, : self.num_learned].clamp(min=0) / self.world.dt)
        return accel, steer * STEER_MAX


class _LaneActions(ActionAdapter):
    """Shared state of the lane-controlled action types: a target route per slot."""

    def __init__(self, world: Any) -> None:
        super().__init__(world)
        shape = (world.num_worlds, world.num_learned)
        self.target = torch.zeros(shape, dtype=torch.long, device=self.device)
        """``[W, L]`` route (lane) the lane controller steers to."""
        self.origin = torch.zeros_like(self.target)
        """``[W, L]`` route the car was on when its current lane change started."""
        self.lane_neighbors = world.scenario.lane_neighbors

    def _on_new(self, new: torch.Tensor) -> None:
        route = self.world.state.route[:, : self.num_learned]
        self.target.copy_(torch.where(new, route, self.target))
        self.origin.copy_(torch.where(new, route, self.origin))

    def _side_route(self, side: int) -> torch.Tensor:
        """Route of the lane left (0) / right (1) of each car's current route (-1: none)."""
        route = self.world.state.route[:, : self.num_learned]
        if self.lane_neighbors is None:
            return torch.full_like(route, -1)
        return self.lane_neighbors[route, side]

    def _settle(self) -> None:
        """A finished lane change (the car is on its target lane) becomes the new origin."""
        route = self.world.state.route[:, : self.num_learned]
        self.origin.copy_(torch.where(route == self.target, route, self.origin))


class MetaActions(_LaneActions):
    """highway-env's ``DiscreteMetaAction``: a target lane (LANE_LEFT / LANE_RIGHT) and a target
    speed index (FASTER / SLOWER) over :data:`META_SPEED_FRACTIONS` of the top speed limit, tracked by
    the lane controller and the proportional speed controller ``accel = KP_A (v_target - v)``."""

    name = "meta"
    discrete = True

    def __init__(self, world: Any) -> None:
        super().__init__(world)
        if world.cfg.meta_target_speeds:
            self.speeds = torch.tensor(world.cfg.meta_target_speeds, dtype=torch.float32, device=self.device)
        else:
            frac = META_SPEED_FRACTIONS.get(world.scenario.name, META_SPEED_FRACTIONS["highway"])
            top = float(world.routes.speed_limit.max())
            self.speeds = torch.tensor(frac, dtype=torch.float32, device=self.device) * top
        """Target speeds [m/s]."""
        self.speed_idx = torch.zeros_like(self.target)

    def _make_space(self) -> gymnasium.Space:
        return gymnasium.spaces.Discrete(5)

    def _initial_last(self) -> float:
        return 1.0

    def command_features(self) -> list[tuple[str, float, float]]:
        """The speed the car is told to track and its lane change in progress (-1 left, +1 right):
        FASTER / SLOWER / LANE_* act on this state, so a policy needs it to know what they will do."""
        return [("command_target_speed", 0.0, float(self.speeds.max())), ("command_lane_change", -1.0, 1.0)]

    def command_state(self) -> torch.Tensor:
        route = self.world.state.route[:, : self.num_learned]
        change = torch.zeros_like(route, dtype=torch.float32)
        if self.lane_neighbors is not None:
            change = (self.target == self.lane_neighbors[route, 1]).float() - (
                self.target == self.lane_neighbors[route, 0]
            ).float()
        return torch.stack([self.speeds[self.speed_idx], change], -1)

    def _on_new(self, new: torch.Tensor) -> None:
        super()._on_new(new)
        v = self.world.state.speed[:, : self.num_learned]
        nearest = (v.unsqueeze(-1) - self.speeds).abs().argmin(-1)
        self.speed_idx.copy_(torch.where(new, nearest, self.speed_idx))

    def _command(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        self._settle()
        for side, code in ((0, 0), (1, 2)):  # LANE_LEFT, LANE_RIGHT; not a loop over cars
            cand = self._side_route(side)
            go = (actions == code) & (cand >= 0)
            self.target.copy_(torch.where(go, cand, self.target))
        n_s = self.speeds.numel()
        self.speed_idx.copy_((self.speed_idx + (actions == 3).long() - (actions == 4).long()).clamp(0, n_s - 1))
        v = self.world.state.speed[:, : self.num_learned]
        p = self.world.params
        accel = (META_KP * (self.speeds[self.speed_idx] - v)).clamp(-p.brake_max, p.acc_max)
        return accel, self.lane_steer(self.target)

    def expert(self) -> torch.Tensor:
        """The scripted driver's decision in the current state as meta actions ``[W, L]`` (labels
        for imitation, :mod:`mazone.policies.imitation`).

        Speed: FASTER / SLOWER towards the target speed nearest to the speed the scripted command
        (IDM behind the leader, emergency braking) would reach in :data:`META_EXPERT_HORIZON`
        seconds, IDLE when the current target is that one. Lane: MOBIL (the scripted cars' rule and
        parameters) evaluated for each learned car that is not changing lanes; a change to the left /
        right lane is LANE_LEFT / LANE_RIGHT, except where the speed decision is SLOWER: braking
        comes first, so a policy that misses the lane change still brakes behind a slower car (the
        expert's own trips are as safe and as fast either way; docs/training.md).
        """
        w, n_l = self.world, self.num_learned
        st = w.state
        route = st.route[:, :n_l]
        v = st.speed[:, :n_l]
        p = w.params
        # The speed the scripted command would reach in META_EXPERT_HORIZON s; its nearest target
        # speed is where the expert steers the speed index (one FASTER / SLOWER per step).
        reach = v + META_EXPERT_HORIZON * w.ctl.accel[:, :n_l]
        goal = (reach.unsqueeze(-1) - self.speeds).abs().argmin(-1)
        label = torch.where(goal > self.speed_idx, 3, torch.where(goal < self.speed_idx, 4, 1))
        if self.lane_neighbors is None:
            return label
        steady = (route == self.target) & (st.lateral[:, :n_l].abs() < 1.0) & st.alive[:, :n_l]
        active = torch.zeros_like(st.alive)
        active[:, :n_l] = steady
        choice = mobil(st, w.routes, self.lane_neighbors, p, w.nb, active)[:, :n_l]
        brake = label == 4
        label = torch.where((choice == self.lane_neighbors[route, 0]) & ~brake, 0, label)
        label = torch.where((choice == self.lane_neighbors[route, 1]) & ~brake, 2, label)
        return label


class AccActions(ActionAdapter):
    """The highway paper's ACC agent: one acceleration in ``[-1, 1]`` x 5 m/s^2; the lane
    controller keeps the car on its lane."""

    name = "acc"

    def _make_space(self) -> gymnasium.Space:
        return gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def _command(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        route = self.world.state.route[:, : self.num_learned]
        return actions[..., 0].clamp(-1, 1) * ACCEL_MAX, self.lane_steer(route)


class ManeuverActions(_LaneActions):
    """The highway paper's Maneuver agent with an RSS safety mask.

    Actions (:data:`MANEUVER_NAMES`): ``follow_lane`` (keep the current target lane; a lane change in
    progress continues), ``prepare_lane_change_left/right`` (keep the lane, and match the gap of the
    lane on that side: the acceleration is also bounded by IDM behind that lane's leader),
    ``lane_change_left/right`` (target the lane on that side), ``abort`` (return to the lane the
    current lane change started from). Longitudinal control is the scripted cars' IDM (with their
    right-of-way and emergency braking); lateral control the scripted lane controller.

    Mask (:meth:`action_mask`, from :func:`mazone.core.rss.side_safety`): ``follow_lane`` always;
    ``prepare`` when the lane exists; ``lane_change`` when no lane change is in progress and the
    change is RSS-safe; ``abort`` when a lane change is in progress and the RSS longitudinal
    distances to the leader and follower in the origin lane hold. A masked action that is sent anyway
    is executed as ``follow_lane``.
    """

    name = "maneuver"
    discrete = True

    def __init__(self, world: Any, params: rss.RSSParams | None = None) -> None:
        super().__init__(world)
        self.rss = params or rss.RSSParams()
        self.executed = torch.zeros_like(self.target)
        """``[W, L]`` the maneuver executed in the last step (a masked request becomes ``follow_lane``)."""

    def _make_space(self) -> gymnasium.Space:
        return gymnasium.spaces.Discrete(6)

    def safety(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(safe_left, safe_right)`` ``[W, L]`` lane changes RSS-safe in the current state."""
        w = self.world
        nb = rss.learned_neighbors(w.state, self.num_learned)
        return rss.side_safety(w.state, w.routes, self.lane_neighbors, nb, self.num_learned, self.rss)

    def action_mask(self) -> torch.Tensor:
        self.sync()
        self._settle()
        safe_l, safe_r = self.safety()
        changing = self.target != self.origin
        has_l, has_r = self._side_route(0) >= 0, self._side_route(1) >= 0
        w = self.world
        nb = rss.learned_neighbors(w.state, self.num_learned)
        back = rss.lane_gaps(w.state, w.routes, self.origin, nb, self.num_learned)
        v = w.state.speed[:, : self.num_learned]
        abort = changing & back.safe(v, self.rss)
        return torch.stack(
            [
                torch.ones_like(has_l),
                has_l,
                has_r,
                has_l & safe_l & ~changing,
                has_r & safe_r & ~changing,
                abort,
            ],
            -1,
        )

    def _command(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mask = self.action_mask()
        actions = torch.where(mask.gather(-1, actions.unsqueeze(-1)).squeeze(-1), actions, torch.zeros_like(actions))
        for side, code in ((0, 3), (1, 4)):  # lane_change_left, lane_change_right
            cand = self._side_route(side)
            go = actions == code
            self.origin.copy_(torch.where(go, self.world.state.route[:, : self.num_learned], self.origin))
            self.target.copy_(torch.where(go, cand, self.target))
        self.target.copy_(torch.where(actions == 5, self.origin, self.target))
        w = self.world
        n_l = self.num_learned
        accel = w.ctl.accel[:, :n_l]
        prep = (actions == 1) | (actions == 2)
        if bool(prep.any()):
            side_route = torch.where(actions == 1, self._side_route(0), self._side_route(1))
            nb = rss.learned_neighbors(w.state, n_l)
            gaps = rss.lane_gaps(w.state, w.routes, side_route, nb, n_l)
            sub = learned_view(w.state, n_l)
            v_des = sub.v0 * w.routes.gather(w.routes.speed_limit, sub.route, w.routes.point_index(sub.s))
            d = gaps.gap_front + sub.length  # centre distance for IDM (two half lengths)
            a_gap = idm_free(sub.speed, v_des, w.params) - idm_interaction(
                sub.speed, sub.speed - gaps.v_front, d, sub.time_wanted, w.params.distance_wanted, w.params
            )
            a_gap = torch.where(gaps.gap_front < INF / 2, a_gap, accel)
            a_gap = torch.maximum(a_gap.clamp(-w.params.brake_max, w.params.acc_max), -sub.speed.clamp(min=0) / w.dt)
            accel = torch.where(prep & (side_route >= 0), torch.minimum(accel, a_gap), accel)
        self.executed = actions
        return accel, self.lane_steer(self.target)


ADAPTERS: dict[str, type[ActionAdapter]] = {
    "continuous": ContinuousActions,
    "steer_gas_brake": SteerGasBrakeActions,
    "discrete5": Discrete5Actions,
    "discrete36": Discrete36Actions,
    "meta": MetaActions,
    "acc": AccActions,
    "maneuver": ManeuverActions,
}
"""``action_type`` -> adapter class."""

ACTION_NAMES: dict[str, tuple[str, ...]] = {
    "continuous": ("acceleration", "steering"),
    "steer_gas_brake": ("steering", "gas", "brake"),
    "discrete5": DISCRETE5_NAMES,
    "discrete36": tuple(f"steer{s:+.2f}_throttle{t:.1f}" for s in CARLA_STEER for t in CARLA_THROTTLE),
    "meta": META_NAMES,
    "acc": ("acceleration",),
    "maneuver": MANEUVER_NAMES,
}
"""Names of the action components (continuous) or of the actions (discrete)."""


def make_adapter(action_type: str, world: Any) -> ActionAdapter:
    """The adapter of ``action_type`` for ``world``."""
    if action_type not in ADAPTERS:
        raise ValueError(f"action_type {action_type!r} is not valid; choose one of {sorted(ADAPTERS)}")
    return ADAPTERS[action_type](world)


__all__ = ["ACTION_NAMES", "ADAPTERS", "ActionAdapter", "ManeuverActions", "make_adapter"]
