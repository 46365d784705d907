"""Lane keeping: highway-env's ``ControlledVehicle.steering_control``, batched."""

from __future__ import annotations

import math

import torch

from mazone.core.control.idm import IDMParams
from mazone.core.geometry.road import RouteSet, wrap_to_pi
from mazone.core.state import VehicleState
from mazone.core.tensor_ops import not_zero

MAX_HEADING_OFFSET = math.pi / 4
"""Largest heading offset [rad] from the lane's heading the lateral command may ask for."""

SLIP_EDGE = 1e-3
"""Distance [rad] kept from +-pi/2 by the slip angle: float32 ``asin(+-1)`` lands just past it,
where ``tan`` flips sign."""


def steering_control(st: VehicleState, routes: RouteSet, lateral: torch.Tensor, p: IDMParams) -> torch.Tensor:
    """highway-env's ``ControlledVehicle.steering_control`` towards the centreline of ``st.route``.

    Args:
        lateral: ``[W, V]`` offset from the target route's centreline [m] (positive right).

    Returns:
        ``[W, V]`` steering angle [rad].
    """
    idx = routes.point_index(st.s + st.speed * p.tau_pursuit)
    future_heading = routes.gather(routes.heading, st.route, idx)
    lat_speed_cmd = -p.kp_lateral * lateral
    heading_cmd = torch.asin(torch.clamp(lat_speed_cmd / not_zero(st.speed), -1, 1))
    heading_ref = future_heading + torch.clamp(heading_cmd, -MAX_HEADING_OFFSET, MAX_HEADING_OFFSET)
    heading_rate_cmd = p.kp_heading * wrap_to_pi(heading_ref - st.heading)
    slip = torch.asin(torch.clamp(st.length / 2 / not_zero(st.speed) * heading_rate_cmd, -1, 1))
    slip = slip.clamp(-math.pi / 2 + SLIP_EDGE, math.pi / 2 - SLIP_EDGE)
    steer = torch.atan(2 * torch.tan(slip))
    return torch.clamp(steer, -p.max_steering, p.max_steering)
