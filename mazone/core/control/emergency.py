"""Emergency braking: full brake when a neighbour will come too close at constant velocities."""

from __future__ import annotations

import torch

from mazone.accel.base import BrakeCars, PairOps
from mazone.core.control.idm import IDMParams
from mazone.core.geometry.conflicts import ConflictTable
from mazone.core.neighbors import Neighbors
from mazone.core.state import VehicleState


def emergency_brake(
    st: VehicleState,
    p: IDMParams,
    nb: Neighbors,
    ops: PairOps,
    conflicts: ConflictTable | None = None,
    yielding: torch.Tensor | None = None,
) -> torch.Tensor:
    """``[W, V]`` bool: a neighbour ahead will come closer than the bodies' half-widths plus a margin
    within :attr:`IDMParams.emergency_horizon` at constant velocities. With ``conflicts`` (the
    routes' conflict zones), also a moving neighbour on a conflicting route that crosses the car's
    heading (by more than 30 degrees) and will come closer than the margin between the two boxes at
    the time of closest approach (the half-widths alone miss a long car passing in front), unless
    that neighbour is ``yielding`` (``[W, V]``: it holds at its stop line, before the zone). The
    car itself is predicted at a crawl at least, so that a stopped car does not pull away into a
    car standing in its path. The pair part runs in ``ops``."""
    cars = BrakeCars(
        x=st.x,
        y=st.y,
        c=torch.cos(st.heading),
        s=torch.sin(st.heading),
        speed=st.speed,
        v_self=st.speed.clamp(min=p.emergency_min_speed),
        width=st.width,
        radius=0.5 * torch.sqrt(st.length * st.length + st.width * st.width),
        half_l=st.length / 2,
        half_w=st.width / 2,
        route=st.route,
        yielding=torch.zeros_like(st.alive) if yielding is None else yielding,
    )
    table = None if conflicts is None else conflicts.exists
    return ops.brake_pairs(nb, cars, table, p.emergency_margin, p.emergency_horizon)
