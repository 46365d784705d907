"""Road geometry: highway-env ``RoadNetwork`` compiled to batched route polylines.

A *route* is a sequence of highway-env lanes (``(from, to, index)`` keys). Each route is sampled at a
uniform arc-length step ``ds`` into a polyline, so that the index of the point nearest to arc length
``s`` is simply ``round(s / ds)``: projection, lookahead and speed profiles are gathers, never
searches. Polylines are padded past the route end by straight extrapolation so that positions beyond
the end still project.

Coordinates follow highway-env: ``x`` right, ``y`` down on screen, headings in radians measured from
``+x`` towards ``+y``, lateral offsets positive to the *right* of the direction of travel (highway-env's
``local_coordinates``). All lengths are in metres, speeds in m/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from highway_env.road.road import RoadNetwork

from mazone.core.tensor_ops import take

LaneKey = tuple[str, str, int]

ROUTE_KINDS = ("straight", "right", "left", "u_turn")
"""Turn classification of a route, from its total heading change."""


def wrap_to_pi(x: torch.Tensor) -> torch.Tensor:
    """Wrap angles [rad] to ``[-pi, pi)``."""
    return torch.remainder(x + math.pi, 2 * math.pi) - math.pi


@dataclass(frozen=True)
class RouteSpec:
    """A route before compilation.

    Attributes:
        lanes: highway-env lane keys in driving order.
        spawn_s: arc length [m] where scripted cars enter the route.
        arrive_s: arc length [m] past which a learned car has arrived.
        end_s: arc length [m] where scripted cars leave the world (<= route length).
        learned_spawn: ``(s_min, s_max)`` [m] range where learned cars are placed.
        entry: index of the entry (approach road) the route starts from.
        stop_s: arc length [m] of the stop line before the conflict area (``inf``: none).
    """

    lanes: tuple[LaneKey, ...]
    spawn_s: float
    arrive_s: float
    end_s: float
    learned_spawn: tuple[float, float]
    entry: int
    stop_s: float = math.inf


@dataclass
class RouteSet:
    """Routes sampled into padded polylines, as torch tensors of shape ``[R routes, P points]``.

    Attributes:
        ds: sampling step [m].
        points: ``[R, P, 2]`` centreline positions [m] (``points_x``, ``points_y``: its columns).
        heading: ``[R, P]`` centreline heading [rad].
        seg_x, seg_y: ``[R, P]`` vector from point ``p`` to ``p + 1`` [m] (last one repeats).
        seg_inv_len2: ``[R, P]`` inverse squared length of ``seg`` [1/m^2].
        curvature: ``[R, P]`` signed curvature [1/m] (positive turning right).
        speed_limit: ``[R, P]`` lane speed limit [m/s].
        speed_profile: ``[R, P]`` comfortable speed [m/s]: the speed limit, lowered in curves to a
            lateral acceleration of ``a_lat_max`` and ahead of them so that the car can decelerate at
            ``b_comf``.
        width: ``[R, P]`` lane width [m].
        priority: ``[R, P]`` highway-env lane priority.
        lane_id: ``[R, P]`` global index of the lane each point lies on (-1 past the end).
        lane_offset: ``[R, NL]`` arc length [m] at which lane ``l`` starts on route ``r``;
            ``nan`` where the route does not use the lane.
        shared_until: ``[R, R]`` for routes that start on the same lane, the arc length [m] up to
            which their centrelines stay within ``diverge_clearance`` (cars on them must still
            follow each other there); 0 for routes with different starts.
        length: ``[R]`` route length [m] (without padding).
        spawn_s, arrive_s, end_s, stop_s: ``[R]`` see :class:`RouteSpec`.
        learned_spawn: ``[R, 2]`` spawn interval for learned cars [m].
        entry: ``[R]`` entry index; kind: ``[R]`` index into :data:`ROUTE_KINDS`.
        lane_keys: the global lane keys, in ``lane_id`` order.
        lane_start_s: ``[R, P]`` arc length at which the lane of each point starts on the route [m].
    """

    ds: float
    points: torch.Tensor
    points_x: torch.Tensor
    points_y: torch.Tensor
    heading: torch.Tensor
    seg_x: torch.Tensor
    seg_y: torch.Tensor
    seg_inv_len2: torch.Tensor
    curvature: torch.Tensor
    speed_limit: torch.Tensor
    speed_profile: torch.Tensor
    width: torch.Tensor
    priority: torch.Tensor
    lane_id: torch.Tensor
    lane_offset: torch.Tensor
    shared_until: torch.Tensor
    lane_start_s: torch.Tensor
    length: torch.Tensor
    spawn_s: torch.Tensor
    arrive_s: torch.Tensor
    end_s: torch.Tensor
    stop_s: torch.Tensor
    learned_spawn: torch.Tensor
    entry: torch.Tensor
    kind: torch.Tensor
    lane_keys: tuple[LaneKey, ...]
    specs: tuple[RouteSpec, ...]

    @property
    def num_routes(self) -> int:
        return int(self.points.shape[0])

    @property
    def num_points(self) -> int:
        return int(self.points.shape[1])

    def to(self, device: torch.device | str) -> RouteSet:
        """Return a copy with every tensor on ``device``."""
        fields = {k: (v.to(device) if isinstance(v, torch.Tensor) else v) for k, v in vars(self).items()}
        return RouteSet(**fields)

    def point_index(self, s: torch.Tensor) -> torch.Tensor:
        """Index of the polyline point at arc length ``s`` [m] (clamped to the padded range)."""
        return torch.clamp((s / self.ds).round().long(), 0, self.num_points - 1)

    def gather(self, table: torch.Tensor, route: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        """Gather ``table[route, idx]`` for a per-route table ``[R, P]`` (any batch shape)."""
        return take(table, route * self.num_points + idx)

    def sample(self, route: torch.Tensor, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Centreline position ``[..., 2]`` [m] and heading ``[...]`` [rad] at arc length ``s``."""
        x, y, lin, t = self._sample_xy(route, s)
        h0 = take(self.heading, lin)
        heading = h0 + wrap_to_pi(take(self.heading, lin + 1) - h0) * t
        return torch.stack([x, y], -1), heading

    def sample_xy(self, route: torch.Tensor, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(x, y)`` of :meth:`sample` (the same values; no heading, no stacked copy)."""
        return self._sample_xy(route, s)[:2]

    def _sample_xy(
        self, route: torch.Tensor, s: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(x, y, lin, t)``: the centreline point at ``s``, its segment's flat index and fraction."""
        idx = torch.clamp((s / self.ds).floor().long(), 0, self.num_points - 2)
        t = (s / self.ds - idx.to(s.dtype)).clamp(0.0, 1.0)
        lin = route * self.num_points + idx
        x = take(self.points_x, lin) + take(self.seg_x, lin) * t
        y = take(self.points_y, lin) + take(self.seg_y, lin) * t
        return x, y, lin, t

    def project(
        self,
        route: torch.Tensor,
        pos: torch.Tensor,
        s_hint: torch.Tensor,
        back: int,
        ahead: int,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Project positions onto their routes near a previous arc length.

        Searches the segments from ``s_hint - back * ds`` to ``s_hint + ahead * ds``.

        Args:
            route: ``[...]`` route index per position.
            pos: ``[..., 2]`` positions [m].
            s_hint: ``[...]`` previous arc length [m].
            back: number of segments searched behind the hint.
            ahead: number of segments searched ahead of the hint.

        Returns:
            ``(s, lateral, heading)``: arc length [m], signed lateral offset [m] (positive to the
            right of the direction of travel) and the centreline heading [rad] at the projection.
        """
        # int32 indices and in-place arithmetic: fewer and smaller fresh buffers, the same values
        # (a - b computed as -b + a is exact).
        base = torch.floor(s_hint / self.ds).int()
        offs = torch.arange(-back, ahead + 1, device=pos.device, dtype=torch.int32)
        idx = (base.unsqueeze(-1) + offs).clamp_(0, self.num_points - 1)
        lin = idx + (route.int() * self.num_points).unsqueeze(-1)
        sx, sy = take(self.seg_x, lin), take(self.seg_y, lin)
        dx = take(self.points_x, lin).neg_().add_(pos[..., 0:1])
        dy = take(self.points_y, lin).neg_().add_(pos[..., 1:2])
        inv = take(self.seg_inv_len2, lin)
        t = (dx * sx).add_(dy * sy).mul_(inv).clamp_(0.0, 1.0)
        ex, ey = (sx * t).neg_().add_(dx), (sy * t).neg_().add_(dy)
        best = ex.mul_(ex).add_(ey.mul_(ey)).argmin(-1, keepdim=True)

        def at(v: torch.Tensor) -> torch.Tensor:
            return v.gather(-1, best).squeeze(-1)

        t_b, i_b, sx_b, sy_b, dx_b, dy_b = at(t), at(idx), at(sx), at(sy), at(dx), at(dy)
        s = (i_b.to(pos.dtype) + t_b) * self.ds
        seg_len = torch.sqrt(sx_b * sx_b + sy_b * sy_b).clamp(min=1e-9)
        lateral = (sx_b * dy_b - sy_b * dx_b) / seg_len
        heading = torch.atan2(sy_b, sx_b)
        return s, lateral, heading


def _lane_keys(net: RoadNetwork) -> list[LaneKey]:
    keys = []
    for _from, tos in net.graph.items():
        for _to, lanes in tos.items():
            keys.extend((_from, _to, i) for i in range(len(lanes)))
    return keys


def _speed_profile(limit: np.ndarray, curv: np.ndarray, ds: float, a_lat: float, b: float) -> np.ndarray:
    """Comfortable speed along a polyline: curve limit, then a backward deceleration pass."""
    v = np.minimum(limit, np.sqrt(a_lat / np.maximum(np.abs(curv), 1e-6)))
    for k in range(len(v) - 2, -1, -1):  # init-time only: one pass per route
        v[k] = min(v[k], math.sqrt(v[k + 1] ** 2 + 2 * b * ds))
    return v


def compile_routes(
    net: RoadNetwork,
    specs: list[RouteSpec],
    ds: float = 0.5,
    pad: float = 30.0,
    a_lat_max: float = 3.0,
    b_comf: float = 2.0,
    diverge_clearance: float = 3.0,
    device: torch.device | str = "cpu",
) -> RouteSet:
    """Sample ``specs`` on ``net`` into a :class:`RouteSet`.

    Args:
        net: the highway-env road network the routes drive on.
        specs: the routes.
        ds: sampling step [m].
        pad: straight extrapolation past each route's end [m].
        a_lat_max: lateral acceleration used for curve speeds [m/s^2].
        b_comf: comfortable deceleration used ahead of curves [m/s^2].
        diverge_clearance: centreline distance [m] past which two routes from one lane diverge.
        device: torch device of the result.
    """
    if ds <= 0:
        raise ValueError(f"ds must be > 0 (got {ds})")
    keys = _lane_keys(net)
    key_index = {k: i for i, k in enumerate(keys)}
    lengths = []
    for spec in specs:
        for k in spec.lanes:
            if k not in key_index:
                raise ValueError(f"route lane {k} is not in the road network")
        lengths.append(sum(net.get_lane(k).length for k in spec.lanes))
    num_points = int(math.ceil((max(lengths) + pad) / ds)) + 1
    r_n, p_n, nl = len(specs), num_points, len(keys)
    pts = np.zeros((r_n, p_n, 2))
    head = np.zeros((r_n, p_n))
    limit = np.zeros((r_n, p_n))
    width = np.zeros((r_n, p_n))
    prio = np.zeros((r_n, p_n))
    lane_id = np.full((r_n, p_n), -1, dtype=np.int64)
    lane_start = np.zeros((r_n, p_n))
    lane_offset = np.full((r_n, nl), np.nan)
    for r, spec in enumerate(specs):
        starts = np.cumsum([0.0] + [net.get_lane(k).length for k in spec.lanes])
        for j, k in enumerate(spec.lanes):
            lane_offset[r, key_index[k]] = starts[j]
        s_all = np.arange(p_n) * ds
        for p, s in enumerate(s_all):
            j = int(np.searchsorted(starts, s, side="right") - 1)
            if j >= len(spec.lanes):
                last = net.get_lane(spec.lanes[-1])
                h = last.heading_at(last.length)
                end = last.position(last.length, 0.0)
                extra = s - starts[-1]
                pts[r, p] = end + extra * np.array([math.cos(h), math.sin(h)])
                head[r, p] = h
                lane = last
                lane_start[r, p] = starts[-1]
            else:
                lane = net.get_lane(spec.lanes[j])
                local = s - starts[j]
                pts[r, p] = lane.position(local, 0.0)
                head[r, p] = lane.heading_at(local)
                lane_id[r, p] = key_index[spec.lanes[j]]
                lane_start[r, p] = starts[j]
            limit[r, p] = lane.speed_limit if lane.speed_limit is not None else 30.0
            width[r, p] = lane.width_at(0.0)
            prio[r, p] = lane.priority
    shared = np.zeros((r_n, r_n))
    for a in range(r_n):
        for b in range(r_n):
            if specs[a].lanes[0] == specs[b].lanes[0]:
                apart = np.linalg.norm(pts[a] - pts[b], axis=-1) > diverge_clearance
                shared[a, b] = (np.argmax(apart) if apart.any() else p_n) * ds
    seg = np.concatenate([pts[:, 1:] - pts[:, :-1], pts[:, -1:] - pts[:, -2:-1]], axis=1)
    seg_len2 = np.maximum((seg**2).sum(-1), 1e-12)
    dh = np.angle(np.exp(1j * (np.roll(head, -1, axis=1) - head)))
    dh[:, -1] = 0.0
    curv = dh / ds
    # Smooth curvature over ~2 m so that lane joins do not create spikes.
    kernel = np.ones(max(1, int(2.0 / ds))) / max(1, int(2.0 / ds))
    curv = np.stack([np.convolve(c, kernel, mode="same") for c in curv])
    prof = np.stack([_speed_profile(limit[r].copy(), curv[r], ds, a_lat_max, b_comf) for r in range(r_n)])
    total_turn = np.array(
        [float(np.angle(np.exp(1j * (head[r, int(lengths[r] / ds) - 1] - head[r, 0])))) for r in range(r_n)]
    )
    kind = np.where(
        np.abs(total_turn) < math.pi / 4,
        0,
        np.where(np.abs(total_turn) > 3 * math.pi / 4, 3, np.where(total_turn > 0, 1, 2)),
    )

    def t(a: np.ndarray, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        return torch.as_tensor(np.asarray(a), dtype=dtype, device=device)

    return RouteSet(
        ds=float(ds),
        points=t(pts),
        points_x=t(pts[..., 0]),
        points_y=t(pts[..., 1]),
        heading=t(head),
        seg_x=t(seg[..., 0]),
        seg_y=t(seg[..., 1]),
        seg_inv_len2=t(1.0 / seg_len2),
        curvature=t(curv),
        speed_limit=t(limit),
        speed_profile=t(prof),
        width=t(width),
        priority=t(prio),
        lane_id=t(lane_id, torch.long),
        lane_offset=t(lane_offset),
        shared_until=t(shared),
        lane_start_s=t(lane_start),
        length=t(lengths),
        spawn_s=t([s.spawn_s for s in specs]),
        arrive_s=t([s.arrive_s for s in specs]),
        end_s=t([s.end_s for s in specs]),
        stop_s=t([s.stop_s for s in specs]),
        learned_spawn=t([s.learned_spawn for s in specs]),
        entry=t([s.entry for s in specs], torch.long),
        kind=t(kind, torch.long),
        lane_keys=tuple(keys),
        specs=tuple(specs),
    )
