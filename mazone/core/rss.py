"""Responsibility-Sensitive Safety (RSS) distances and lane gaps of the learned cars, batched.

RSS (Shalev-Shwartz, Shammah, Shashua, 2017, "On a Formal Model of Safe and Scalable Self-driving
Cars"), with the parameters of :class:`RSSParams`:

- Longitudinal (Definition 1), a rear car at speed ``v_r`` behind a front car at ``v_f`` (same
  direction), response time ``rho``::

      d_lon = [ v_r rho + a_acc rho^2 / 2 + (v_r + rho a_acc)^2 / (2 b_min) - v_f^2 / (2 b_max) ]_+

  measured bumper to bumper.
- Lateral (Definition 6), two cars moving towards each other at lateral speeds ``u_1, u_2`` [m/s]
  (each >= 0 towards the other; cars moving apart count as 0)::

      d_lat = mu + sum_i [ (2 u_i + rho a_lat) rho / 2 + (u_i + rho a_lat)^2 / (2 b_lat) ]

  measured side to side.

A situation is *dangerous* (RSS) when both distances are violated. The lane-change check of
:func:`side_safety` applies this to every neighbour on that side with the ego moving laterally at
:attr:`RSSParams.lane_change_speed`, and additionally requires the longitudinal distance to the
future leader and follower in the target lane (where the lateral distance becomes zero).

Lanes left / right of a route are ``ScenarioDef.lane_neighbors``; neighbouring routes share arc
length (as the engine's lane changes assume).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from mazone.core.geometry.road import RouteSet
from mazone.core.neighbors import NeighborLanes, Neighbors, leaders, neighbor_lanes, path_positions, pick, smallest
from mazone.core.state import VehicleState
from mazone.core.tensor_ops import INF

NEIGHBORS = 10
"""Nearest vehicles considered per learned car."""


@dataclass(frozen=True)
class RSSParams:
    """RSS parameters (the values commonly used with highway traffic, e.g. in the RSS paper's examples)."""

    response_time: float = 0.5
    """``rho``: time before the rear car brakes [s]."""
    accel_max: float = 2.0
    """``a_acc``: worst-case acceleration of the rear car during ``rho`` [m/s^2]."""
    brake_min: float = 4.0
    """``b_min``: braking the rear car is guaranteed to apply [m/s^2]."""
    brake_max: float = 8.0
    """``b_max``: hardest braking the front car may apply [m/s^2]."""
    lat_accel_max: float = 0.5
    """``a_lat``: worst-case lateral acceleration during ``rho`` [m/s^2]."""
    lat_brake_min: float = 1.0
    """``b_lat``: guaranteed lateral deceleration [m/s^2]."""
    lat_margin: float = 0.5
    """``mu``: lateral fluctuation margin [m]."""
    lane_change_speed: float = 1.0
    """Lateral speed of the ego during a lane change [m/s]."""


def safe_longitudinal_distance(v_rear: torch.Tensor, v_front: torch.Tensor, p: RSSParams) -> torch.Tensor:
    """RSS minimum bumper gap [m] between a rear car at ``v_rear`` and a front car at ``v_front`` [m/s]."""
    rho, a, b_min, b_max = p.response_time, p.accel_max, p.brake_min, p.brake_max
    v_r, v_f = v_rear.clamp(min=0.0), v_front.clamp(min=0.0)
    d = v_r * rho + 0.5 * a * rho * rho + (v_r + rho * a) ** 2 / (2 * b_min) - v_f * v_f / (2 * b_max)
    return d.clamp(min=0.0)


def safe_lateral_distance(u_1: torch.Tensor, u_2: torch.Tensor, p: RSSParams) -> torch.Tensor:
    """RSS minimum side gap [m] for lateral speeds ``u_1``, ``u_2`` towards each other [m/s]."""
    rho, a, b = p.response_time, p.lat_accel_max, p.lat_brake_min

    def reach(u: torch.Tensor) -> torch.Tensor:
        u = u.clamp(min=0.0)
        return (2 * u + rho * a) * rho / 2 + (u + rho * a) ** 2 / (2 * b)

    return p.lat_margin + reach(u_1) + reach(u_2)


def learned_neighbors(st: VehicleState, num_learned: int, k: int = NEIGHBORS) -> Neighbors:
    """The ``k`` nearest alive cars of every learned slot, from the current state: ``[W, L, k]``."""
    n_l = num_learned
    dx = st.x.unsqueeze(1) - st.x[:, :n_l].unsqueeze(2)
    dy = st.y.unsqueeze(1) - st.y[:, :n_l].unsqueeze(2)
    d2 = dx * dx + dy * dy
    eye = torch.zeros_like(d2, dtype=torch.bool)
    ar = torch.arange(n_l, device=st.x.device)
    eye[:, ar, ar] = True
    d2 = d2.masked_fill(~st.alive.unsqueeze(1) | eye, float("inf"))
    k = max(1, min(k, d2.shape[-1]))
    dist, idx = smallest(d2, k)
    return Neighbors(idx=idx, valid=torch.isfinite(dist) & st.alive[:, :n_l].unsqueeze(2))


@dataclass
class LaneGaps:
    """Leader and follower of each learned car on a lane, ``[W, L]`` (``INF`` gap: none).

    Attributes:
        gap_front, gap_rear: bumper gaps [m]; v_front, v_rear: their speeds [m/s];
        j_front, j_rear: their slot indices.
    """

    gap_front: torch.Tensor
    gap_rear: torch.Tensor
    v_front: torch.Tensor
    v_rear: torch.Tensor
    j_front: torch.Tensor
    j_rear: torch.Tensor

    def safe(self, v_ego: torch.Tensor, p: RSSParams) -> torch.Tensor:
        """``[W, L]`` both RSS longitudinal distances hold (to the leader and from the follower)."""
        ok_f = (self.gap_front >= INF / 2) | (self.gap_front >= safe_longitudinal_distance(v_ego, self.v_front, p))
        ok_r = (self.gap_rear >= INF / 2) | (self.gap_rear >= safe_longitudinal_distance(self.v_rear, v_ego, p))
        return ok_f & ok_r


def lane_gaps(
    st: VehicleState,
    routes: RouteSet,
    route: torch.Tensor,
    nb: Neighbors,
    num_learned: int,
    lanes: NeighborLanes | None = None,
) -> LaneGaps:
    """Leader / follower of every learned car on ``route [W, L]`` (the car's own arc length is used;
    ``lanes``: :func:`mazone.core.neighbors.neighbor_lanes` of ``nb``, computed when not given)."""
    n_l = num_learned
    s_q = path_positions(st, routes, route.clamp(min=0), nb, lanes)
    s_i = st.s[:, :n_l]
    d_f, k_f, d_r, k_r = leaders(nb.valid, s_q, s_i)
    j_f, j_r = pick(nb, k_f), pick(nb, k_r)
    half = st.length[:, :n_l] / 2
    len_f, len_r = st.length.gather(1, j_f) / 2, st.length.gather(1, j_r) / 2
    gap_f = torch.where(d_f < INF / 2, d_f - half - len_f, INF)
    gap_r = torch.where(d_r < INF / 2, d_r - half - len_r, INF)
    heading_i = st.heading[:, :n_l]
    v_f = st.speed.gather(1, j_f) * torch.cos(st.heading.gather(1, j_f) - heading_i)
    v_r = st.speed.gather(1, j_r) * torch.cos(st.heading.gather(1, j_r) - heading_i)
    return LaneGaps(gap_f, gap_r, v_f, v_r, j_f, j_r)


def side_safety(
    st: VehicleState,
    routes: RouteSet,
    lane_neighbors: torch.Tensor | None,
    nb: Neighbors,
    num_learned: int,
    p: RSSParams,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(safe_left, safe_right)`` ``[W, L]``: a lane change to that side is RSS-safe now.

    False where there is no lane on that side. A change is safe when (1) the future leader and
    follower in the target lane keep the RSS longitudinal distance and (2) no neighbour on that side
    is dangerous by RSS (both longitudinal and lateral distances violated, the ego moving sideways at
    :attr:`RSSParams.lane_change_speed`), and no car in the target lane violates the longitudinal
    distance.
    """
    n_l = num_learned
    if lane_neighbors is None:
        no = torch.zeros_like(st.alive[:, :n_l])
        return no, no.clone()
    route = st.route[:, :n_l]
    rh = routes.gather(routes.heading, route, routes.point_index(st.s[:, :n_l]))
    c, s = torch.cos(rh).unsqueeze(2), torch.sin(rh).unsqueeze(2)
    dx = nb.gather(st.x) - st.x[:, :n_l].unsqueeze(2)
    dy = nb.gather(st.y) - st.y[:, :n_l].unsqueeze(2)
    lon = dx * c + dy * s
    lat = -dx * s + dy * c
    v_i = st.speed[:, :n_l] * torch.cos(st.heading[:, :n_l] - rh)
    hj = nb.gather(st.heading) - rh.unsqueeze(2)
    speed_j = nb.gather(st.speed)
    v_j = speed_j * torch.cos(hj)
    vlat_j = speed_j * torch.sin(hj)
    len_i, len_j = st.length[:, :n_l].unsqueeze(2), nb.gather(st.length)
    w_i, w_j = st.width[:, :n_l].unsqueeze(2), nb.gather(st.width)
    route_j, prev_route_j = nb.gather(st.route), nb.gather(st.prev_route)
    lanes = neighbor_lanes(st, routes, nb)
    gap_lon = lon.abs() - (len_i + len_j) / 2
    vi = v_i.unsqueeze(2).expand_as(v_j)
    need_lon = torch.where(lon > 0, safe_longitudinal_distance(vi, v_j, p), safe_longitudinal_distance(v_j, vi, p))
    lon_unsafe = gap_lon < need_lon
    gap_lat = lat.abs() - (w_i + w_j) / 2
    out = []
    for side, sign in ((0, -1.0), (1, 1.0)):  # left (negative lateral), right; not a loop over cars
        cand = lane_neighbors[route, side]
        exists = cand >= 0
        toward_j = -sign * vlat_j  # j's lateral speed towards the ego when j is on this side
        lat_unsafe = gap_lat < safe_lateral_distance(torch.full_like(gap_lat, p.lane_change_speed), toward_j, p)
        on_side = (lat * sign) > 0.5
        danger = (nb.valid & on_side & lon_unsafe & lat_unsafe).any(-1)
        # Every car in the target lane (or leaving it) counts, not only the nearest two.
        c_q = cand.unsqueeze(2)
        in_target = (route_j == c_q) | (prev_route_j == c_q)
        danger |= (nb.valid & in_target & lon_unsafe & exists.unsqueeze(2)).any(-1)
        gaps = lane_gaps(st, routes, cand, nb, n_l, lanes)
        out.append(exists & ~danger & gaps.safe(v_i, p))
    return out[0], out[1]


__all__ = [
    "LaneGaps",
    "RSSParams",
    "lane_gaps",
    "learned_neighbors",
    "safe_lateral_distance",
    "safe_longitudinal_distance",
    "side_safety",
]
