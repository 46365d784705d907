"""Right of way at conflict zones: who holds at the stop line, and where every car must hold.

Car ``i`` (before its stop line and still able to stop there) yields to a neighbour ``j`` when
their routes conflict, their predicted occupancy intervals of the conflict zone overlap (with
:attr:`IDMParams.gap_margin`), and ``j`` has right of way: by the table, because ``j`` is committed
(past its stop line, or pulling away from it after deciding to go), or, between two cars both
waiting at their lines, because ``j`` has waited longer (first come, first served: this also
breaks the four-way deadlock of the right-hand rule). Only the first car of each queue counts: a
car whose leader is nearer than the conflict zone cannot reach it first (otherwise the cars queued
behind a waiting car would block everyone). Committed cars still hold before a conflict zone
another car occupies. Occupancy times use effective speeds: ``i`` going now at
``max(v, (v + v_lim) / 2)``, ``j`` arriving at its fastest ``max(v, 0.6 v_lim)`` and leaving at its
slowest ``max(v, 0.25 v_lim, 2 m/s)``. The pair part runs in a :class:`mazone.accel.PairOps`.
"""

from __future__ import annotations

import torch

from mazone.accel.base import PairOps, YieldCars
from mazone.core.control.idm import IDMParams
from mazone.core.geometry.conflicts import ConflictTable
from mazone.core.geometry.road import RouteSet
from mazone.core.neighbors import Neighbors
from mazone.core.state import VehicleState

MIN_EFFECTIVE_SPEED = 1.0
"""Lowest speed [m/s] the occupancy times of going now or arriving assume."""
ARRIVE_SPEED_SHARE = 0.6
"""Share of the speed limit a neighbour may arrive at a zone with [-]."""
LEAVE_SPEED_SHARE = 0.25
"""Share of the speed limit a neighbour leaves a zone with at least [-]."""
MIN_LEAVE_SPEED = 2.0
"""Lowest speed [m/s] at which a neighbour is assumed to leave a zone."""
ENTERING_ROOM = 1.0
"""[m] beyond the stop margin before its line within which a moving car that did not yield in
the last step is pulling away from the line (committed)."""
ENTERING_SPEED = 0.2
"""The speed [m/s] above which such a car counts as moving."""
LINE_SLACK = 0.5
"""[m]: a front this far before the stop line counts as past it; the stopping distance may
exceed the room by as much."""
STOP_DECELERATION = 6.0
"""Deceleration [m/s^2] with which a car can still stop before its line."""
WAITING_SPEED = 0.5
"""A deciding car slower than this [m/s] with its front within :data:`WAITING_DISTANCE` of its
line waits at it."""
WAITING_DISTANCE = 6.0
"""See :data:`WAITING_SPEED` [m]."""


def right_of_way(
    st: VehicleState,
    routes: RouteSet,
    conf: ConflictTable,
    p: IDMParams,
    nb: Neighbors,
    d_front: torch.Tensor,
    prev_yield: torch.Tensor,
    ops: PairOps,
    follow: bool = False,
) -> tuple[torch.Tensor, torch.Tensor] | tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
    """Which cars must hold at their stop line, and where every car must hold.

    Args:
        nb: the neighbour lists (``[K, W, V]``); d_front: ``[W, V]`` distance to the path leader [m];
        prev_yield: the previous step's decision; ops: the pair operations.
        follow: also return, for the cars whose route has no stop line (a merge: the through lane),
            the car they yield to as a leader to follow: ``(d_lead [W, V], j_lead [W, V])``, its
            centre distance along the car's route (its arc length mapped through the conflict
            zone's entries; ``INF``: none) and slot. Such a car cannot hold at a line; it lets the
            other car in ahead of it instead.

    Returns:
        ``(must_yield [W, V] bool, hold_s [W, V])``: ``hold_s`` is the arc length [m] the car's front
        must stay behind: its stop line when it yields, else the entry of an occupied conflict zone
        (``INF``: none); with ``follow``, ``(must_yield, hold_s, (d_lead, j_lead))``.
    """
    half = st.length / 2
    stop = routes.stop_s[st.route]
    cap = routes.gather(routes.speed_limit, st.route, routes.point_index(st.s))
    front = st.s + half
    v = st.speed.clamp(min=0.0)
    v_go = torch.maximum(v, 0.5 * (v + cap)).clamp(min=MIN_EFFECTIVE_SPEED)
    v_fast = torch.maximum(v, ARRIVE_SPEED_SHARE * cap).clamp(min=MIN_EFFECTIVE_SPEED)
    v_slow = torch.maximum(v, torch.clamp(LEAVE_SPEED_SHARE * cap, min=MIN_LEAVE_SPEED))
    entering = (stop - front < p.stop_margin + ENTERING_ROOM) & ~prev_yield & (st.speed > ENTERING_SPEED)
    committed = (front > stop - LINE_SLACK) | entering
    can_stop = (stop - p.stop_margin - front) > st.speed**2 / (2 * STOP_DECELERATION) - LINE_SLACK
    deciding = ~committed & can_stop & st.alive
    waiting = deciding & (st.speed < WAITING_SPEED) & (stop - front < WAITING_DISTANCE)
    cars = YieldCars(
        route=st.route,
        s=st.s,
        half=half,
        v_go=v_go,
        v_fast=v_fast,
        v_slow=v_slow,
        d_front=d_front,
        wait=st.wait,
        vid=st.vid,
        waiting=waiting,
        committed=committed,
        can_stop=can_stop,
    )
    if follow:
        may_follow = torch.isinf(stop) & deciding
        yields, zone, d_lead, j_lead = ops.yield_pairs_with_leaders(
            nb, cars, conf, p.gap_margin, p.yield_horizon, may_follow
        )
    else:
        yields, zone = ops.yield_pairs(nb, cars, conf, p.gap_margin, p.yield_horizon)
    must_yield = yields & deciding
    hold = torch.where(must_yield, stop, zone)
    if follow:
        return must_yield, hold, (d_lead, j_lead)
    return must_yield, hold
