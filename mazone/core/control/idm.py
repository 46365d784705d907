"""The Intelligent Driver Model (highway-env's ``IDMVehicle``), batched over ``[W, V]`` cars.

``IDMParams`` holds every constant of the scripted controllers (IDM, lane keeping, MOBIL, right of
way, emergency braking), highway-env's values unless noted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from mazone.core.geometry.road import RouteSet
from mazone.core.state import VehicleState
from mazone.core.tensor_ops import INF, not_zero

SPEED_PROFILE_LOOKAHEAD = 2.0
"""Arc length [m] ahead of a car's centre where :func:`longitudinal` reads its desired speed
(the speed profile slows down before a turn a little before the car reaches it)."""

MIN_STOP_DISTANCE = 0.05
"""Smallest centre distance [m] to a hold point the stop term uses (keeps ``d`` away from 0)."""


@dataclass(frozen=True)
class IDMParams:
    """Longitudinal and lateral controller constants (highway-env's values unless noted)."""

    acc_max: float = 6.0
    """Maximum acceleration command [m/s^2] (``IDMVehicle.ACC_MAX``)."""
    brake_max: float = 8.0
    """Maximum braking [m/s^2] (mazone: emergency braking beyond highway-env's symmetric clip)."""
    comfort_acc_max: float = 3.0
    """IDM maximum acceleration ``a`` [m/s^2] (``COMFORT_ACC_MAX``)."""
    comfort_acc_min: float = -5.0
    """IDM comfortable deceleration ``-b`` [m/s^2] (``COMFORT_ACC_MIN``)."""
    distance_wanted: float = 10.0
    """Jam distance between centres ``d0`` [m] (``DISTANCE_WANTED = 5 + LENGTH``)."""
    delta: float = 4.0
    """Velocity exponent [-] (``DELTA``)."""
    tau_pursuit: float = 0.1
    """Look-ahead time of the heading reference [s] (``TAU_PURSUIT``)."""
    kp_lateral: float = 1 / 0.6
    """Lateral position gain [1/s] (``KP_LATERAL``)."""
    kp_heading: float = 1 / 0.2
    """Heading gain [1/s] (``KP_HEADING``)."""
    max_steering: float = math.pi / 3
    """Steering clip [rad] (``MAX_STEERING_ANGLE``)."""
    politeness: float = 0.0
    """MOBIL politeness [-] (``POLITENESS``)."""
    lane_change_min_gain: float = 0.2
    """MOBIL acceleration gain threshold [m/s^2] (``LANE_CHANGE_MIN_ACC_GAIN``)."""
    lane_change_max_braking: float = 2.0
    """MOBIL maximum braking imposed on the new follower [m/s^2]."""
    lane_change_delay: float = 1.0
    """Time between lane-change decisions [s] (``LANE_CHANGE_DELAY``)."""
    stop_margin: float = 1.0
    """Front-bumper distance kept before a stop line when yielding [m] (mazone)."""
    gap_margin: float = 1.0
    """Time margin between two cars' occupancy of a conflict zone [s] (mazone)."""
    yield_horizon: float = 6.0
    """Cars reaching the conflict later than this are ignored [s] (mazone)."""
    emergency_horizon: float = 1.5
    """Horizon of the constant-velocity collision check [s] (mazone)."""
    emergency_margin: float = 1.0
    """Lateral margin of the collision check [m] (mazone)."""
    emergency_min_speed: float = 2.0
    """Speed at least assumed for the car itself in the collision check [m/s] (mazone)."""


def idm_free(v: torch.Tensor, v_des: torch.Tensor, p: IDMParams) -> torch.Tensor:
    """Free-road IDM term ``a (1 - (v / v0)^delta)`` [m/s^2] at speed ``v`` and desired speed
    ``v_des`` [m/s]."""
    return p.comfort_acc_max * (1 - torch.pow(v.clamp(min=0) / not_zero(v_des).abs(), p.delta))


def desired_gap(
    v: torch.Tensor, dv: torch.Tensor, time_wanted: torch.Tensor, d0: torch.Tensor | float, p: IDMParams
) -> torch.Tensor:
    """IDM desired centre distance ``d* = d0 + v T + v dv / (2 sqrt(a b))`` [m] at speed ``v`` and
    closing speed ``dv`` [m/s], time headway ``time_wanted`` [s] and jam distance ``d0`` [m]."""
    ab = -p.comfort_acc_max * p.comfort_acc_min
    return d0 + v * time_wanted + v * dv / (2 * math.sqrt(ab))


def idm_interaction(
    v: torch.Tensor,
    dv: torch.Tensor,
    d: torch.Tensor,
    time_wanted: torch.Tensor,
    d0: torch.Tensor | float,
    p: IDMParams,
) -> torch.Tensor:
    """IDM interaction term ``a (d* / d)^2`` [m/s^2] for centre distance ``d`` and closing speed ``dv``."""
    d_star = desired_gap(v, dv, time_wanted, d0, p)
    return p.comfort_acc_max * torch.pow(d_star.clamp(min=0) / not_zero(d), 2)


def longitudinal(
    st: VehicleState,
    routes: RouteSet,
    p: IDMParams,
    d_front: torch.Tensor,
    j_front: torch.Tensor,
    hold_s: torch.Tensor,
) -> torch.Tensor:
    """IDM acceleration [m/s^2] behind the path leader ``j_front`` (at centre distance ``d_front``
    [m]) and before the hold point ``hold_s`` [m] (a stop line or an occupied conflict zone;
    ``INF``: none)."""
    v_des = st.v0 * routes.gather(routes.speed_profile, st.route, routes.point_index(st.s + SPEED_PROFILE_LOOKAHEAD))
    a = idm_free(st.speed, v_des, p)
    v_front = st.speed.gather(1, j_front) * torch.cos(st.heading.gather(1, j_front) - st.heading)
    inter = idm_interaction(st.speed, st.speed - v_front, d_front, st.time_wanted, p.distance_wanted, p)
    a_follow = torch.where(d_front < INF, a - inter, a)
    d_stop = (hold_s - st.s).clamp(min=MIN_STOP_DISTANCE)
    inter_stop = idm_interaction(st.speed, st.speed, d_stop, st.time_wanted, st.length / 2 + p.stop_margin, p)
    a_stop = torch.where(hold_s < INF / 2, a - inter_stop, INF)
    return torch.minimum(a_follow, a_stop)
