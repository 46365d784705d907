"""The reference pair operations in plain torch: one ``[K, W, V]`` tensor per intermediate, the
same code eager and compiled, on any device."""

from __future__ import annotations

import torch

from mazone.accel.base import BrakeCars, CarBoxes, PairOps, YieldCars
from mazone.core.collision import neighbor_collisions, overlap_parts
from mazone.core.geometry.conflicts import ConflictTable
from mazone.core.geometry.road import RouteSet
from mazone.core.neighbors import Neighbors, leader, path_positions
from mazone.core.state import VehicleState
from mazone.core.tensor_ops import INF, any_along, take

CROSSING_MIN_SIN = 0.5
"""A neighbour crosses the car's heading when the sine of the angle between them exceeds this
(30 degrees)."""

CROSSING_MIN_SPEED = 0.5
"""A crossing neighbour slower than this [m/s] is left to the centre check."""

ZONE_SLACK = 0.5
"""[m] around a conflict zone's ends within which a car counts as occupying it or, for the car
itself, as having reached it."""

PENDING_SLACK = 1.0
"""[m] past a zone's exit for which a neighbour still counts as pending there."""

WAIT_TIE = 1e-3
"""Waiting times [s] closer than this count as equal (then the older vehicle id goes first)."""

MIN_REL_SPEED2 = 1e-6
"""Floor [m^2/s^2] of the squared relative speed the time of closest approach divides by."""

MIN_LEAD_DISTANCE = 0.1
"""Smallest centre distance [m] of a car yielded to as a leader (alongside counts as just ahead)."""


class ReferencePairOps(PairOps):
    """:class:`PairOps` in torch (the definition the other implementations are tested against)."""

    def _path_leader(self, st: VehicleState, routes: RouteSet, nb: Neighbors) -> tuple[torch.Tensor, torch.Tensor]:
        s_q = path_positions(st, routes, st.route, nb)
        return leader(nb.valid_f, s_q, st.s, nb.dim)

    def _yield_pairs(
        self, nb: Neighbors, cars: YieldCars, conf: ConflictTable, gap_margin: float, yield_horizon: float
    ) -> tuple[torch.Tensor, torch.Tensor]:
        yields, zone, _ = self._yield(nb, cars, conf, gap_margin, yield_horizon)
        return yields, zone

    def _yield_pairs_with_leaders(
        self,
        nb: Neighbors,
        cars: YieldCars,
        conf: ConflictTable,
        gap_margin: float,
        yield_horizon: float,
        may_follow: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        yields, zone, (exists, pair_yields, s_in_i, s_j, s_in_j) = self._yield(
            nb, cars, conf, gap_margin, yield_horizon
        )
        # The car yielded to, mapped onto the car's route through the zone entries, from where its
        # front is ahead of the car's rear.
        s_i, half_i, half_j = nb.row(cars.s), nb.row(cars.half), nb.gather(cars.half)
        d_pair = (s_in_i + (s_j - s_in_j)) - s_i
        lead = pair_yields & nb.row(may_follow) & (d_pair + half_i + half_j > 0)
        d_pair = torch.where(lead, d_pair.clamp(min=MIN_LEAD_DISTANCE), INF)
        d_pair = torch.where(exists, d_pair, INF)
        d_lead, k_lead = d_pair.min(nb.dim, keepdim=True)
        j_lead = nb.idx.gather(nb.dim, k_lead).squeeze(nb.dim)
        d_lead = d_lead.squeeze(nb.dim)
        j_lead = torch.where(d_lead < INF, j_lead, torch.zeros_like(j_lead))
        return yields, zone, d_lead, j_lead

    @staticmethod
    def _yield(
        nb: Neighbors, cars: YieldCars, conf: ConflictTable, gap_margin: float, yield_horizon: float
    ) -> tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, ...]]:
        """:meth:`yield_pairs` and the pair tensors the leaders are read from."""
        r_n = conf.exists.shape[0]
        at_i, at_j = nb.row, nb.gather
        route32 = cars.route.int()  # int32 lookups: half the bytes of int64 on the pair tensors
        exists = take(conf.exists, at_j(route32).add_(at_i(route32 * r_n))) & nb.valid
        route_i, route_j = at_i(cars.route), at_j(cars.route)
        lin = route_i * r_n + route_j
        lin_t = route_j * r_n + route_i
        s_in_i, s_out_i = take(conf.s_in, lin), take(conf.s_out, lin)
        s_in_j, s_out_j = take(conf.s_in, lin_t), take(conf.s_out, lin_t)
        s_i, half_i, s_j, half_j = at_i(cars.s), at_i(cars.half), at_j(cars.s), at_j(cars.half)
        v_go_i = at_i(cars.v_go)
        t_i_in = (s_in_i - (s_i + half_i)).clamp(min=0) / v_go_i
        t_i_out = (s_out_i + half_i - s_i).clamp(min=0) / v_go_i
        t_j_in = (s_in_j - (s_j + half_j)).clamp(min=0) / at_j(cars.v_fast)
        t_j_out = (s_out_j + half_j - s_j).clamp(min=0) / at_j(cars.v_slow)
        overlap = (t_i_in < t_j_out + gap_margin) & (t_j_in < t_i_out + gap_margin)
        first_j = (at_j(cars.d_front) - 2 * half_j) > (s_in_j - s_j)
        pending = (s_j - half_j < s_out_j + PENDING_SLACK) & (t_j_in < yield_horizon) & first_j
        w_i, w_j = at_i(cars.wait), at_j(cars.wait)
        earlier_j = (w_j > w_i + WAIT_TIE) | (((w_j - w_i).abs() <= WAIT_TIE) & (at_j(cars.vid) < at_i(cars.vid)))
        both_wait = at_i(cars.waiting) & at_j(cars.waiting)
        j_prior = torch.where(take(conf.tie, lin) | both_wait, earlier_j, take(conf.b_has_priority, lin))
        j_prior |= at_j(cars.committed)
        pair_yields = pending & overlap & j_prior
        occupied = (s_j + half_j > s_in_j - ZONE_SLACK) & (s_j - half_j < s_out_j + ZONE_SLACK)
        before = s_i + half_i < s_in_i - ZONE_SLACK
        blocked = occupied & before & at_i(cars.committed | ~cars.can_stop)
        yields = any_along(exists & pair_yields, nb.dim)
        zone = torch.where(exists & blocked, s_in_i, INF).amin(nb.dim)
        return yields, zone, (exists, pair_yields, s_in_i, s_j, s_in_j)

    def _brake_pairs(
        self, nb: Neighbors, cars: BrakeCars, conflicts: torch.Tensor | None, margin: float, horizon: float
    ) -> torch.Tensor:
        c, s = cars.c, cars.s
        vx, vy = cars.speed * c, cars.speed * s
        # In place on fresh gathers (fewer pair buffers; x + y * t computed as y * t + x is exact).
        px = nb.gather(cars.x).sub_(nb.row(cars.x))
        py = nb.gather(cars.y).sub_(nb.row(cars.y))
        rvx = nb.gather(vx).sub_(nb.row(cars.v_self * c))
        rvy = nb.gather(vy).sub_(nb.row(cars.v_self * s))
        dot = (px * rvx).add_(py * rvy)
        t = torch.neg(dot).div_((rvx * rvx).add_(rvy * rvy).clamp_(min=MIN_REL_SPEED2)).clamp_(0.0, horizon)
        dx, dy = rvx.mul_(t).add_(px), rvy.mul_(t).add_(py)
        reach = nb.gather(cars.width).add_(nb.row(cars.width)).div_(2).add_(margin)
        ahead = (px * nb.row(c)).add_(py * nb.row(s)) > 0.0
        closing = ahead & (dot < 0) & nb.valid
        d2 = dx * dx + dy * dy
        threat = (d2 < reach.mul_(reach)) & closing
        if conflicts is None:
            return any_along(threat, nb.dim)
        # Crossing neighbours: the boxes (this car's grown by the margin on every side) at the
        # closest approach, for the closing pairs within the bounding radii plus the margin.
        near = nb.gather(cars.radius).add_(nb.row(cars.radius)).add_(margin)
        cand = closing & (d2 < near.mul_(near))
        r_n = conflicts.shape[0]
        c_i, s_i, c_j, s_j = nb.row(c), nb.row(s), nb.gather(c), nb.gather(s)
        ok = take(conflicts, nb.row(cars.route) * r_n + nb.gather(cars.route))
        ok &= (s_j * c_i - c_j * s_i).abs() > CROSSING_MIN_SIN
        ok &= nb.gather(cars.speed) > CROSSING_MIN_SPEED
        ok &= ~nb.gather(cars.yielding)
        boxes = overlap_parts(
            dx,
            dy,
            nb.row(cars.half_l) + margin,
            nb.row(cars.half_w) + margin,
            nb.gather(cars.half_l),
            nb.gather(cars.half_w),
            c_i,
            s_i,
            c_j,
            s_j,
        )
        return any_along(threat | (cand & ok & boxes), nb.dim)

    def _collisions(self, boxes: CarBoxes, idx: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        b = boxes
        return neighbor_collisions(b.x, b.y, b.heading, b.length, b.width, idx, valid, k_first=True)
