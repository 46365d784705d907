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
| ``maneuver`` | ``Discrete(6)`` + mask | highway paper's Maneuver agent (see :class:`.maneuver.ManeuverActions`) |

A brake stops the car and holds it: no command takes a learned car's speed below 0 within a step
(``continuous`` alone reverses, up to the config's ``max_reverse_speed``, default 0). Steering is
positive to the right (``y`` down, highway-env's frame). The lane and speed
controllers of ``meta``, ``acc`` and ``maneuver`` are the scripted cars' own
(:func:`mazone.core.control.steering.steering_control`, IDM); per-slot controller state (target lane, target
speed, current maneuver) is reset whenever a new car enters a slot.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from mazone.core.actions.base import ActionAdapter
from mazone.core.actions.continuous import AccActions, ContinuousActions, SteerGasBrakeActions
from mazone.core.actions.discrete import (
    CARLA_STEER,
    CARLA_THROTTLE,
    DISCRETE5_NAMES,
    Discrete5Actions,
    Discrete36Actions,
)
from mazone.core.actions.maneuver import MANEUVER_NAMES, ManeuverActions
from mazone.core.actions.meta import META_NAMES, MetaActions

if TYPE_CHECKING:
    from mazone.core.protocols import WorldView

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


def make_adapter(action_type: str, world: WorldView) -> ActionAdapter:
    """The adapter of ``action_type`` for ``world``."""
    if action_type not in ADAPTERS:
        raise ValueError(f"action_type {action_type!r} is not valid; choose one of {sorted(ADAPTERS)}")
    return ADAPTERS[action_type](world)


__all__ = ["ACTION_NAMES", "ADAPTERS", "make_adapter"]
