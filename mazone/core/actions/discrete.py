"""Discretised steering and throttle: ``discrete5`` (CarIntersect) and ``discrete36`` (CARLA)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import gymnasium
import torch

from mazone.core.actions.base import ACCEL_MAX, STEER_MAX, ActionAdapter, pedals

if TYPE_CHECKING:
    from mazone.core.protocols import WorldView

COAST_DECEL = 1.0
"""discrete36 only: deceleration at zero throttle [m/s^2] (CARLA's engine braking; Algorithm 1 has no brake)."""
DISCRETE5 = ((0.0, 0.0, 0.0), (-0.6, 0.0, 0.0), (0.6, 0.0, 0.0), (0.0, 0.9, 0.0), (0.0, 0.0, 1.0))
"""CarIntersect Table 2: (steer, gas, brake) of noop, left steer, right steer, gas, brake."""
DISCRETE5_NAMES = ("noop", "left", "right", "gas", "brake")
CARLA_STEER = (-0.9, -0.25, -0.1, -0.05, 0.0, 0.05, 0.1, 0.25, 0.9)
"""CARLA Algorithm 1 steering values (``action // 4``)."""
CARLA_THROTTLE = (0.0, 0.3, 0.7, 1.0)
"""CARLA Algorithm 1 throttle values (``action % 4``)."""


class Discrete5Actions(ActionAdapter):
    """CarIntersect Table 2 (the Rainbow agent's discretisation of steer / gas / brake)."""

    name = "discrete5"
    discrete = True

    def __init__(self, world: WorldView) -> None:
        super().__init__(world)
        self.table = torch.tensor(DISCRETE5, dtype=torch.float32, device=self.device)

    def _make_space(self) -> gymnasium.Space:
        return gymnasium.spaces.Discrete(5)

    def _command(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        sgb = self.table[actions]
        return pedals(sgb[..., 0], sgb[..., 1], sgb[..., 2])


class Discrete36Actions(ActionAdapter):
    """CARLA Algorithm 1: ``steering = CARLA_STEER[a // 4]``, ``throttle = CARLA_THROTTLE[a % 4]``."""

    name = "discrete36"
    discrete = True

    def __init__(self, world: WorldView) -> None:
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


__all__ = ["CARLA_STEER", "CARLA_THROTTLE", "DISCRETE5_NAMES", "Discrete5Actions", "Discrete36Actions"]
