"""Kinematic bicycle model, identical to ``highway_env.vehicle.kinematics.Vehicle.step``."""

from __future__ import annotations

import torch

MAX_SPEED = 40.0
"""Maximum reachable speed [m/s] (highway-env ``Vehicle.MAX_SPEED``)."""
MIN_SPEED = -40.0
"""Minimum reachable speed [m/s] (highway-env ``Vehicle.MIN_SPEED``)."""


def clip_acceleration(speed: torch.Tensor, accel: torch.Tensor) -> torch.Tensor:
    """highway-env's ``clip_actions`` speed bounds: no acceleration past ``MAX_SPEED``/``MIN_SPEED``."""
    accel = torch.where(speed > MAX_SPEED, torch.minimum(accel, MAX_SPEED - speed), accel)
    return torch.where(speed < MIN_SPEED, torch.maximum(accel, MIN_SPEED - speed), accel)


def bicycle_step(
    x: torch.Tensor,
    y: torch.Tensor,
    heading: torch.Tensor,
    speed: torch.Tensor,
    accel: torch.Tensor,
    steer: torch.Tensor,
    length: torch.Tensor | float,
    dt: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Integrate one step of the kinematic bicycle model (explicit Euler, like highway-env).

    Args:
        x, y: position [m]; heading: yaw [rad]; speed: [m/s] (any broadcastable shape).
        accel: acceleration command [m/s^2], already clipped by :func:`clip_acceleration`.
        steer: front-wheel angle [rad].
        length: vehicle length [m] (the wheelbase is ``length / 2`` from the centre).
        dt: time step [s].

    Returns:
        The new ``(x, y, heading, speed)``.
    """
    beta = torch.atan(0.5 * torch.tan(steer))
    x = x + speed * torch.cos(heading + beta) * dt
    y = y + speed * torch.sin(heading + beta) * dt
    heading = heading + speed * torch.sin(beta) / (length / 2) * dt
    speed = speed + accel * dt
    return x, y, heading, speed
