"""The default vector observation of a learned car, batched over ``[W, L]`` learned slots.

Layout (``observation_layout``): ``ego`` (own state), ``route`` (lookahead points of the route
centreline in the ego frame and the route's turn), ``road`` (stop line, intersection, right-of-way
and lane sensors), ``neighbor_0 .. neighbor_{K-1}`` (the K nearest vehicles in the ego frame, nearest
first). Every feature has a declared raw range ``[low, high]`` in physical units and is normalised to
``[-1, 1]`` (then clipped): ``obs = 2 (raw - low) / (high - low) - 1``. Empty neighbour slots are all
zeros after normalisation, except ``presence`` which is -1.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch

from mazone.core.geometry.road import RouteSet
from mazone.core.neighbors import self_infinity, smallest_for
from mazone.core.state import VehicleState
from mazone.core.tensor_ops import as_float, fmask, materialize

NEIGHBOR_FEATURES = ("presence", "x", "y", "vx", "vy", "cos_h", "sin_h", "learned")
"""Per-neighbour features: presence flag, relative position [m], relative velocity [m/s] in the
ego frame (x forward, y right), relative heading, whether it is a learned car."""


@dataclass(frozen=True)
class ObservationSpec:
    """Feature names, raw ranges and the layout of the default observation."""

    names: tuple[str, ...]
    low: np.ndarray
    high: np.ndarray
    layout: dict[str, slice]
    critic_names: tuple[str, ...]

    @property
    def size(self) -> int:
        return len(self.names)


Feature = tuple[str, float, float]
"""A feature: ``(name, raw low, raw high)``."""


def feature_table() -> tuple[list[Feature], dict[str, slice], Callable[[str, list[Feature]], None]]:
    """An empty feature list, its layout, and ``group(name, items)`` appending a named block to both."""
    feats: list[Feature] = []
    layout: dict[str, slice] = {}

    def group(name: str, items: list[Feature]) -> None:
        layout[name] = slice(len(feats), len(feats) + len(items))
        feats.extend(items)

    return feats, layout, group


def make_spec(
    num_neighbors: int,
    lookahead_points: int,
    lookahead_spacing: float,
    neighbor_radius: float,
    speed_scale: float,
    off_road_lateral: float,
) -> ObservationSpec:
    """Build the feature list with raw ranges for a scenario."""
    feats, layout, group = feature_table()

    group(
        "ego",
        [
            ("ego_speed", -2.0, speed_scale),
            ("ego_accel", -8.0, 8.0),
            ("ego_steer", -math.pi / 3, math.pi / 3),
            ("ego_lateral", -off_road_lateral, off_road_lateral),
            ("ego_heading_err_sin", -1.0, 1.0),
            ("ego_heading_err_cos", -1.0, 1.0),
            ("ego_speed_limit", 0.0, speed_scale),
            ("ego_dist_to_goal", 0.0, 300.0),
        ],
    )
    reach = lookahead_points * lookahead_spacing * 1.1
    route = []
    for k in range(1, lookahead_points + 1):
        route += [(f"route_{k}_x", -reach, reach), (f"route_{k}_y", -reach, reach)]
    route += [("route_right", 0.0, 1.0), ("route_straight", 0.0, 1.0), ("route_left", 0.0, 1.0)]
    group("route", route)
    group(
        "road",
        [
            ("road_dist_to_stop_line", -30.0, 100.0),
            ("road_in_intersection", 0.0, 1.0),
            ("road_must_yield", 0.0, 1.0),
            ("road_lane_left", 0.0, 1.0),
            ("road_lane_right", 0.0, 1.0),
        ],
    )
    vr = 2 * speed_scale
    for k in range(num_neighbors):
        rng = {
            "presence": (0.0, 1.0),
            "x": (-neighbor_radius, neighbor_radius),
            "y": (-neighbor_radius, neighbor_radius),
            "vx": (-vr, vr),
            "vy": (-vr, vr),
            "cos_h": (-1.0, 1.0),
            "sin_h": (-1.0, 1.0),
            "learned": (0.0, 1.0),
        }
        group(f"neighbor_{k}", [(f"neighbor_{k}_{f}", *rng[f]) for f in NEIGHBOR_FEATURES])
    critic = ["critic_x", "critic_y", "critic_cos_h", "critic_sin_h", "critic_age"]
    for k in range(num_neighbors):
        critic += [f"critic_neighbor_{k}_dist_to_stop", f"critic_neighbor_{k}_must_yield", f"critic_neighbor_{k}_turn"]
    names = tuple(f[0] for f in feats)
    return ObservationSpec(
        names=names,
        low=np.array([f[1] for f in feats], dtype=np.float32),
        high=np.array([f[2] for f in feats], dtype=np.float32),
        layout=layout,
        critic_names=names + tuple(critic),
    )


class Observer:
    """Computes observations of the learned slots from the world state (eagerly; a compiled
    engine's is a :class:`CompiledObserver`)."""

    compiled: ClassVar[bool] = False
    """The observation runs compiled: blocks are concatenated, not written into one buffer
    (``torch.compile`` cannot trace ``out=`` into a non-contiguous view; inductor turns writes
    into slices of one buffer into a chain of selects evaluated at every element), and per-car
    tensors read at every neighbour are computed once into a buffer."""

    def __init__(
        self,
        spec: ObservationSpec,
        routes: RouteSet,
        num_learned: int,
        num_neighbors: int,
        lookahead_points: int,
        lookahead_spacing: float,
        neighbor_radius: float,
        extent: tuple[float, float, float, float],
        lane_neighbors: torch.Tensor | None,
        device: torch.device,
    ) -> None:
        self.spec = spec
        self.select = smallest_for(self.compiled)
        self.routes = routes
        self.num_learned = num_learned
        self.k = num_neighbors
        self.radius = neighbor_radius
        self.extent = extent
        self.lane_neighbors = lane_neighbors
        self.look = torch.arange(1, lookahead_points + 1, device=device, dtype=torch.float32) * lookahead_spacing
        self.low = torch.as_tensor(spec.low, device=device)
        self.scale = torch.as_tensor(2.0 / (spec.high - spec.low), device=device)
        self.empty_neighbor = torch.zeros(len(NEIGHBOR_FEATURES), device=device)
        self.empty_neighbor[0] = -1.0

    def per_car(self, x: torch.Tensor) -> torch.Tensor:
        """``x``, read at many neighbours: compiled, computed once into a buffer
        (:func:`mazone.core.tensor_ops.materialize`)."""
        return materialize(x) if self.compiled else x

    def stack_into(self, tensors: list[torch.Tensor], out: torch.Tensor) -> torch.Tensor:
        """``torch.stack(tensors, -1)`` written into ``out`` (a view of a larger buffer); compiled,
        stacked and copied (the same values)."""
        if self.compiled:
            return out.copy_(torch.stack(tensors, -1))
        return torch.stack(tensors, -1, out=out)

    def normalize(self, raw: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
        """Raw features ``[..., F]`` -> ``[-1, 1]`` (clipped), into ``out`` if given (eager)."""
        # In place after the first op: one output buffer instead of four (the same arithmetic).
        return torch.sub(raw, self.low, out=out).mul_(self.scale).sub_(1.0).clamp_(-1.0, 1.0)

    def normalize_head(self, raw: torch.Tensor) -> torch.Tensor:
        """Like :meth:`normalize` for the features before the neighbour blocks."""
        n = raw.shape[-1]
        return ((raw - self.low[:n]) * self.scale[:n] - 1.0).clamp(-1.0, 1.0)

    def neighbors(self, st: VehicleState) -> tuple[torch.Tensor, torch.Tensor]:
        """``(index [W, L, K], valid [W, L, K])`` of the K nearest alive vehicles within the radius."""
        n_l = self.num_learned
        dx = st.x.unsqueeze(1) - st.x[:, :n_l].unsqueeze(2)
        dy = st.y.unsqueeze(1) - st.y[:, :n_l].unsqueeze(2)
        # Empty slots and the car itself at infinity (adding 0 / inf is exact), then the radius.
        inf = float("inf")
        pen = torch.where(st.alive, 0.0, inf).unsqueeze(1) + self_infinity(st.x.shape[1], st.x.device)[:n_l]
        d2 = dx.mul_(dx).add_(dy.mul_(dy)).add_(pen)
        # Beyond the radius: d2 / 0 = inf (d2 > 0 there), else d2 / 1 (exact; no torch.where).
        d2 = d2 / fmask(torch.lt, d2, self.radius**2, d2)
        k = min(self.k, d2.shape[-1])
        dist, idx = self.select(d2, k, sorted=True)
        valid = torch.isfinite(dist)
        if k < self.k:
            pad = self.k - k
            idx = torch.cat([idx, idx.new_zeros(*idx.shape[:-1], pad)], -1)
            valid = torch.cat([valid, valid.new_zeros(*valid.shape[:-1], pad)], -1)
        return idx, valid

    def observe(
        self, st: VehicleState, must_yield: torch.Tensor, stop_s: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Observations of the learned slots.

        Returns:
            ``(joint [W, L, Fc], raw [W, L, F], neighbor_ids [W, L, K])``: ``joint`` is the critic
            input, the normalised observation ``[..., :F]`` followed by the privileged features
            (one buffer: the observation is a view of it, no concatenation copy).
        """
        n_l = self.num_learned
        sl = slice(0, n_l)
        x, y, v = st.x[:, sl], st.y[:, sl], st.speed[:, sl]
        route, s = st.route[:, sl], st.s[:, sl]
        # cos / sin of every slot's heading (the neighbours' are gathered from them below).
        cos_all, sin_all = self.per_car(torch.cos(st.heading)), self.per_car(torch.sin(st.heading))
        c, sn = cos_all[:, sl], sin_all[:, sl]
        routes = self.routes
        limit = routes.gather(routes.speed_limit, route, routes.point_index(s))
        # The raw vector is written block by block into one buffer (no concatenation copies);
        # a compiled engine concatenates the blocks instead (see :attr:`compiled`).
        lay = self.spec.layout
        raw = None if self.compiled else torch.empty(*x.shape, self.spec.size, device=x.device)
        blocks: list[torch.Tensor] = []

        def put(tensors: list[torch.Tensor], where: slice, shape: tuple[int, ...] = ()) -> torch.Tensor:
            """Stack ``tensors`` into the columns ``where`` of ``raw`` (viewed as ``shape``);
            compiled, append them as the next block (the calls come in column order)."""
            if raw is None:
                assert where.start == sum(b.shape[-1] for b in blocks), "blocks out of layout order"
                blocks.append(torch.stack(tensors, -1).flatten(x.dim()))
                return blocks[-1].unflatten(-1, shape) if shape else blocks[-1]
            out = raw[..., where]
            return self.stack_into(tensors, out.unflatten(-1, shape) if shape else out)

        put(
            [
                v,
                st.accel[:, sl],
                st.steer[:, sl],
                st.lateral[:, sl],
                torch.sin(st.heading_err[:, sl]),
                torch.cos(st.heading_err[:, sl]),
                limit,
                (st.goal_s[:, sl] - s).clamp(min=0.0),
            ],
            lay["ego"],
        )
        look_route = route.unsqueeze(-1).expand(*route.shape, self.look.numel())
        px, py = routes.sample_xy(look_route, s.unsqueeze(-1) + self.look)
        rx, ry = px - x.unsqueeze(-1), py - y.unsqueeze(-1)
        lx = rx * c.unsqueeze(-1) + ry * sn.unsqueeze(-1)
        ly = -rx * sn.unsqueeze(-1) + ry * c.unsqueeze(-1)
        kind = routes.kind[route]
        r0, n_look = lay["route"].start, self.look.numel()
        put([lx, ly], slice(r0, r0 + 2 * n_look), (n_look, 2))
        put([(kind == 1).float(), (kind == 0).float(), (kind == 2).float()], slice(r0 + 2 * n_look, lay["route"].stop))
        stop = stop_s[:, sl]
        has_stop = torch.isfinite(stop)
        to_stop = torch.where(has_stop, stop - s, torch.full_like(s, 100.0))
        in_inter = has_stop & (s > stop) & (s < routes.arrive_s[route] - 25.0)
        if self.lane_neighbors is not None:
            nb = self.lane_neighbors[route]
            lane_l, lane_r = (nb[..., 0] >= 0).float(), (nb[..., 1] >= 0).float()
        else:
            lane_l = lane_r = torch.zeros_like(s)
        put([to_stop, in_inter.float(), must_yield[:, sl].float(), lane_l, lane_r], lay["road"])
        idx, valid = self.neighbors(st)
        gx, gy = st.x.gather(1, idx.flatten(1)).view_as(idx), st.y.gather(1, idx.flatten(1)).view_as(idx)
        gv = st.speed.gather(1, idx.flatten(1)).view_as(idx)
        ddx, ddy = gx - x.unsqueeze(-1), gy - y.unsqueeze(-1)
        ce, se = c.unsqueeze(-1), sn.unsqueeze(-1)
        nx, ny = ddx * ce + ddy * se, -ddx * se + ddy * ce
        # The neighbours' cos / sin gathered: fewer values than the K per car.
        gc = cos_all.gather(1, idx.flatten(1)).view_as(idx)
        gsn = sin_all.gather(1, idx.flatten(1)).view_as(idx)
        dvx_w = gv * gc - (v * c).unsqueeze(-1)
        dvy_w = gv * gsn - (v * sn).unsqueeze(-1)
        nvx, nvy = dvx_w * ce + dvy_w * se, -dvx_w * se + dvy_w * ce
        # cos / sin of the relative heading from the gathered ones (angle-difference identities:
        # no trigonometric call per neighbour, the values to about 1e-7).
        cos_rel = gc * ce + gsn * se
        sin_rel = gsn * ce - gc * se
        learned = st.learned.gather(1, idx.flatten(1)).view_as(idx).float()
        # Compiled, the flag would otherwise be recomputed from the selection's keys by every
        # feature that reads it.
        valid_f = self.per_car(as_float(valid))
        keep = valid_f.unsqueeze(-1)
        # Empty neighbour slots: zeros, presence -1 (both raw and normalised forms say "nobody").
        # Every feature is finite, so the masks are products (x * 1 + e * 0 is exact), and the
        # whole raw vector is normalised at once (the same formula per feature).
        n0 = lay["neighbor_0"].start
        feats = [valid_f, nx, ny, nvx, nvy, cos_rel, sin_rel, learned]
        nb_shape = (self.k, len(NEIGHBOR_FEATURES))
        n_obs, n_extra = self.spec.size, 5 + 3 * self.k
        joint = None
        if raw is not None:
            put(feats, slice(n0, None), nb_shape).mul_(keep)
            joint = torch.empty(*x.shape, n_obs + n_extra, device=x.device)
            obs = self.normalize(raw, out=joint[..., :n_obs])
            nb_obs = obs[..., n0:].unflatten(-1, nb_shape)
            nb_obs.mul_(keep)
            nb_obs[..., 0].sub_(1 - valid_f)  # presence: 1 - 0 = 1, -0 - 1 = -1 (the empty slot's value)
        else:  # the same values, out of place
            nb_raw = torch.stack(feats, -1) * keep
            raw = torch.cat([*blocks, nb_raw.flatten(-2)], -1)
            full = self.normalize(raw)
            # The presence column minus 1 - valid, the others minus 0 (x - 0 is x): no concatenation.
            first = (torch.arange(nb_shape[1], device=x.device) == 0).to(torch.float32)
            nb_obs = full[..., n0:].unflatten(-1, nb_shape) * keep - (1 - valid_f).unsqueeze(-1) * first
            head, nb_flat = full[..., :n0], nb_obs.flatten(-2)
        vid = st.vid.gather(1, idx.flatten(1)).view_as(idx)
        ids = torch.where(valid, vid, torch.full_like(vid, -1))
        # Privileged information for a centralised critic.
        xmin, xmax, ymin, ymax = self.extent
        gs = st.s.gather(1, idx.flatten(1)).view_as(idx)
        g_stop = stop_s.gather(1, idx.flatten(1)).view_as(idx)
        g_to_stop = torch.where(torch.isfinite(g_stop), (g_stop - gs) / 100.0, torch.ones_like(gs)).clamp(-1, 1)
        g_yield = must_yield.gather(1, idx.flatten(1)).view_as(idx).float()
        g_kind = routes.kind[st.route.gather(1, idx.flatten(1)).view_as(idx)].float() / 3.0
        critic = torch.empty(*x.shape, n_extra, device=x.device) if joint is None else joint[..., n_obs:]
        self.stack_into(
            [
                2 * (x - xmin) / (xmax - xmin) - 1,
                2 * (y - ymin) / (ymax - ymin) - 1,
                c,
                sn,
                (st.age[:, sl].float() / 500.0).clamp(max=1.0),
            ],
            critic[..., :5],
        )
        self.stack_into([g_to_stop, g_yield, g_kind], critic[..., 5:].unflatten(-1, (self.k, 3))).mul_(keep)
        critic.clamp_(-1, 1)
        if joint is None:  # compiled: one concatenation
            joint = torch.cat([head, nb_flat, critic], -1)
        return joint, raw, ids


class CompiledObserver(Observer):
    """The :class:`Observer` of a compiled engine (the same values)."""

    compiled = True
