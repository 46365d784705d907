"""Continuous action types: ``continuous`` (highway-env), ``steer_gas_brake`` (CarIntersect),
``acc`` (the highway paper's ACC agent)."""

from __future__ import annotations

import gymnasium
import numpy as np
import torch

from mazone.core.actions.base import ACCEL_MAX, STEER_MAX, ActionAdapter, pedals


class ContinuousActions(ActionAdapter):
    """``[acceleration, steering]`` in ``[-1, 1]`` (clipped), x ``[5 m/s^2, pi/4 rad]``; a negative
    acceleration at rest reverses, up to the config's ``max_reverse_speed`` (default 0: it holds)."""

    name = "continuous"
    reverses = True

    def _make_space(self) -> gymnasium.Space:
        return gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def _command(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        a = actions.clamp(-1.0, 1.0)
        return a[..., 0] * ACCEL_MAX, a[..., 1] * STEER_MAX


class SteerGasBrakeActions(ActionAdapter):
    """CarIntersect's continuous control: steering in [-1, 1], gas and brake in [0, 1] (clipped)."""

    name = "steer_gas_brake"

    def _make_space(self) -> gymnasium.Space:
        return gymnasium.spaces.Box(np.array([-1, 0, 0], np.float32), np.array([1, 1, 1], np.float32), dtype=np.float32)

    def _command(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return pedals(actions[..., 0].clamp(-1, 1), actions[..., 1].clamp(0, 1), actions[..., 2].clamp(0, 1))


class AccActions(ActionAdapter):
    """The highway paper's ACC agent: one acceleration in ``[-1, 1]`` x 5 m/s^2; the lane
    controller keeps the car on its lane."""

    name = "acc"

    def _make_space(self) -> gymnasium.Space:
        return gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def _command(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        route = self.world.state.route[:, : self.num_learned]
        return actions[..., 0].clamp(-1, 1) * ACCEL_MAX, self.lane_steer(route)


__all__ = ["AccActions", "ContinuousActions", "SteerGasBrakeActions"]
