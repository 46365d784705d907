"""MOBIL lane changes (highway-env's ``IDMVehicle.mobil``), batched over cars."""

from __future__ import annotations

import torch

from mazone.core.control.idm import IDMParams, idm_free, idm_interaction
from mazone.core.geometry.road import RouteSet
from mazone.core.neighbors import Neighbors, leaders, neighbor_lanes, path_positions, pick
from mazone.core.state import VehicleState
from mazone.core.tensor_ops import INF

CLEAR_GAP = 2.0
"""Room [m] beyond its own length a car needs to its new leader and its new follower."""

BESIDE_MARGIN = 8.0
"""A car two lanes over within the changing car's length plus this [m] (along the route) could
merge into the same gap in the same step: no change while one is there."""


def mobil(
    st: VehicleState,
    routes: RouteSet,
    lane_neighbors: torch.Tensor,
    p: IDMParams,
    nb: Neighbors,
    active: torch.Tensor,
    dense: bool = False,
) -> torch.Tensor:
    """MOBIL lane-change decision (highway-env's ``IDMVehicle.mobil``), batched over cars.

    Args:
        lane_neighbors: ``[R, 2]`` route of the lane to the left / right of each route (-1: none).
        nb: neighbour lists (leaders and followers are searched among them).
        active: ``[W, V]`` bool, cars allowed to decide this step.
        dense: evaluate both candidate lanes without first checking (a host sync) whether any
            car can use them (for ``torch.compile``; the same decisions).

    Returns:
        ``[W, V]`` the route each car drives on after the decision.
    """
    lanes = neighbor_lanes(st, routes, nb)
    d_of, k_of, d_or, k_or = leaders(nb.valid_f, path_positions(st, routes, st.route, nb, lanes), st.s, nb.dim)
    j_of, j_or = pick(nb, k_of), pick(nb, k_or)
    self_a = _idm_of(st, routes, p, None, j_of, d_of)
    old_f_a = _idm_of(st, routes, p, j_or, None, d_or)
    old_f_pred = _idm_of(st, routes, p, j_or, j_of, d_or + d_of)
    best_gain = torch.full_like(st.s, -INF)
    choice = st.route.clone()
    for side in range(2):  # the two candidate lanes, not a loop over vehicles
        cand = lane_neighbors[st.route, side]
        ok = active & (cand >= 0)
        if not dense and not bool(ok.any()):
            continue
        cand_c = cand.clamp(min=0)
        d_nf, k_nf, d_nr, k_nr = leaders(nb.valid_f, path_positions(st, routes, cand_c, nb, lanes), st.s, nb.dim)
        j_nf, j_nr = pick(nb, k_nf), pick(nb, k_nr)
        has_rear = d_nr < INF
        new_f_a = _idm_of(st, routes, p, j_nr, j_nf, d_nr + d_nf)
        new_f_pred = _idm_of(st, routes, p, j_nr, None, d_nr)
        safe = ~has_rear | (new_f_pred >= -p.lane_change_max_braking)
        self_pred = _idm_of(st, routes, p, None, j_nf, d_nf)
        polite = torch.where(has_rear, new_f_pred - new_f_a, 0.0) + torch.where(d_or < INF, old_f_pred - old_f_a, 0.0)
        gain = self_pred - self_a + p.politeness * polite
        clear = (d_nf > st.length + CLEAR_GAP) & (d_nr > st.length + CLEAR_GAP)
        far = lane_neighbors[cand_c, side]
        if dense or bool((far >= 0).any()):
            s_far = path_positions(st, routes, far.clamp(min=0), nb, lanes) - nb.row(st.s)
            beside = nb.valid & (s_far.abs() < nb.row(st.length) + BESIDE_MARGIN)
            clear &= ~(beside.any(nb.dim) & (far >= 0))
        change = ok & safe & clear & (gain >= p.lane_change_min_gain) & (gain > best_gain)
        best_gain = torch.where(change, gain, best_gain)
        choice = torch.where(change, cand_c, choice)
    return choice


def _idm_of(
    st: VehicleState,
    routes: RouteSet,
    p: IDMParams,
    who: torch.Tensor | None,
    front: torch.Tensor | None,
    d: torch.Tensor,
) -> torch.Tensor:
    """IDM acceleration [m/s^2] of car ``who`` (``None``: each row's own car) behind car ``front``
    (``None``: the row's own car) at centre distance ``d`` [m] (``>= INF / 2``: free road)."""

    def at(x: torch.Tensor, j: torch.Tensor | None) -> torch.Tensor:
        return x if j is None else x.gather(1, j)

    v, h = at(st.speed, who), at(st.heading, who)
    v_des = at(st.v0, who) * routes.gather(routes.speed_limit, at(st.route, who), routes.point_index(at(st.s, who)))
    a = idm_free(v, v_des, p)
    v_f = at(st.speed, front) * torch.cos(at(st.heading, front) - h)
    inter = idm_interaction(v, v - v_f, d, at(st.time_wanted, who), p.distance_wanted, p)
    return torch.where(d < INF / 2, a - inter, a)
