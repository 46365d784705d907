"""Kinematic bicycle model, identical to ``highway_env.vehicle.kinematics.Vehicle.step``."""

from __future__ import annotations

import torch

MAX_SPEED = 40.0
"""Maximum reachable speed [m/s] (highway-env ``Vehicle.MAX_SPEED``)."""
MIN_SPEED = -40.0
"""Minimum reachable speed [m/s] (highway-env ``Vehicle.MIN_SPEED``). No car comes near it: the
learned cars' commands are floored by :func:`limit_braking`, the scripted controller stops at 0."""
MAX_REVERSE_SPEED = 5.0
"""Largest reverse speed an action space may declare [m/s] (the range of ``max_reverse_speed``): a
real car reverses at a few m/s."""


def clip_acceleration(speed: torch.Tensor, accel: torch.Tensor) -> torch.Tensor:
    """highway-env's ``clip_actions`` speed bounds: no acceleration past ``MAX_SPEED``/``MIN_SPEED``."""
    accel = torch.where(speed > MAX_SPEED, torch.minimum(accel, MAX_SPEED - speed), accel)
    return torch.where(speed < MIN_SPEED, torch.maximum(accel, MIN_SPEED - speed), accel)


def limit_braking(speed: torch.Tensor, accel: torch.Tensor, dt: float, floor: float = 0.0) -> torch.Tensor:
    """``accel`` [m/s^2] limited so that one step of :func:`bicycle_step` takes ``speed`` [m/s] no
    lower than ``floor`` [m/s] (``<= 0``): a brake stops the car within the step and holds it (the
    scripted controller's ``accel >= -speed / dt``); a car already below ``floor`` gets no further
    negative acceleration. ``dt`` is the step [s]."""
    least = (floor - speed).clamp(max=0.0) / dt
    # Rounding of ``speed + least * dt`` can land an ulp or two below the floor: step ``least``
    # towards zero where it does, twice (enough for the rounding of that sum).
    zero = torch.zeros_like(least)
    for _ in range(2):
        least = torch.where(speed + least * dt < floor, torch.nextafter(least, zero), least)
    return torch.maximum(accel, least)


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
