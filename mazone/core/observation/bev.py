"""The top-down raster observations (``observation="bev"`` and ``"vector+bev"``).

The raster is ego-centred and heading-up: the ego sits :data:`BEV_EGO_ROW` of the way down the
image, one pixel is ``bev_resolution`` metres, columns grow to the ego's right. The road channel
is sampled (one affine map per ego, ``grid_sample``) from a static raster of every route's lane
area built once per world; route, vehicles and ego are stamped by scattering points sampled over
the route centreline and the car bodies. Everything runs on the world's device.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch

from mazone.core.observation.default import Observation, ObservationSet, set_spec

if TYPE_CHECKING:
    from mazone.core.actions.base import ActionAdapter
    from mazone.core.config import ScenarioConfig
    from mazone.core.protocols import WorldView

BEV_CHANNELS = ("bev_road", "bev_route", "bev_vehicles", "bev_ego")
BEV_EGO_ROW = 0.75
"""Ego position down the raster (0 top, 1 bottom) [-]: it sees three times farther ahead than behind."""
STATIC_RESOLUTION = 0.5
"""Resolution of the static road raster [m/px]."""


class StaticRoad:
    """A raster of every route's lane area over the road's extent (1 on the road), on the device."""

    def __init__(self, world: WorldView, resolution: float = STATIC_RESOLUTION, margin: float = 10.0) -> None:
        routes = world.routes
        xmin, xmax, ymin, ymax = world.scenario.extent
        self.x0, self.y0 = xmin - margin, ymin - margin
        self.res = resolution
        self.w = int(math.ceil((xmax - xmin + 2 * margin) / resolution))
        self.h = int(math.ceil((ymax - ymin + 2 * margin) / resolution))
        dev = world.device
        keep = torch.arange(routes.num_points, device=dev).unsqueeze(0) * routes.ds <= routes.length.unsqueeze(1)
        pts = routes.points[keep]  # [M, 2]
        half = (routes.width[keep] / 2).unsqueeze(1)  # [M, 1]
        r_max = float(routes.width.max()) / 2
        step = resolution / 2
        o = torch.arange(-r_max, r_max + step, step, device=dev)
        ox, oy = torch.meshgrid(o, o, indexing="ij")
        ox, oy = ox.flatten(), oy.flatten()
        inside = ox * ox + oy * oy <= half * half  # [M, O]
        px = ((pts[:, 0:1] + ox - self.x0) / resolution).floor().long()
        py = ((pts[:, 1:2] + oy - self.y0) / resolution).floor().long()
        ok = inside & (px >= 0) & (px < self.w) & (py >= 0) & (py < self.h)
        grid = torch.zeros(self.h * self.w, device=dev)
        grid[(py * self.w + px)[ok]] = 1.0
        self.grid = grid.view(1, 1, self.h, self.w)

    def lookup(self, pts: torch.Tensor) -> torch.Tensor:
        """Raster value at world points ``pts [..., 2]`` (nearest pixel; 0 outside)."""
        px = ((pts[..., 0] - self.x0) / self.res).floor().long()
        py = ((pts[..., 1] - self.y0) / self.res).floor().long()
        ok = (px >= 0) & (px < self.w) & (py >= 0) & (py < self.h)
        flat = self.grid.view(-1)[(py.clamp(0, self.h - 1) * self.w + px.clamp(0, self.w - 1))]
        return torch.where(ok, flat, 0.0)


class BevRaster:
    """The ego-centred top-down raster ``[W, L, 4, H, W]`` (channels :data:`BEV_CHANNELS`)."""

    def __init__(self, world: WorldView, size: int, resolution: float) -> None:
        self.world = world
        self.n_l = world.num_learned
        self.size = size
        self.res = resolution
        self.road = StaticRoad(world)
        dev = world.device
        self.ego_row = BEV_EGO_ROW * size
        rows = torch.arange(size, device=dev, dtype=torch.float32) + 0.5
        cols = torch.arange(size, device=dev, dtype=torch.float32) + 0.5
        self.fwd = ((self.ego_row - rows) * resolution).view(size, 1).expand(size, size)
        self.right = ((cols - size / 2) * resolution).view(1, size).expand(size, size)
        behind = (size - self.ego_row) * resolution
        ahead = self.ego_row * resolution
        self.route_s = torch.arange(-behind, ahead, resolution / 2, device=dev)
        # Body sample points at cell centres of a grid finer than half a pixel of a 6 m x 2.5 m car.
        n_u = min(64, math.ceil(6.0 / (0.5 * resolution)))
        n_v = min(32, math.ceil(2.5 / (0.5 * resolution)))
        u = (torch.arange(n_u, device=dev, dtype=torch.float32) + 0.5) / n_u - 0.5
        v = (torch.arange(n_v, device=dev, dtype=torch.float32) + 0.5) / n_v - 0.5
        bu, bv = torch.meshgrid(u, v, indexing="ij")
        self.body_u, self.body_v = bu.flatten(), bv.flatten()
        self.shape = (len(BEV_CHANNELS), size, size)
        self._u = (2 * torch.arange(size, device=dev, dtype=torch.float32) + 1) / size - 1

    def _stamp(self, out: torch.Tensor, fwd: torch.Tensor, right: torch.Tensor, valid: torch.Tensor) -> None:
        """Mark ego-frame points ``[N, P]`` [m] in ``out [N, H * W]`` (a channel of the raster)."""
        col = (right / self.res + self.size / 2).floor().long()
        row = (self.ego_row - fwd / self.res).floor().long()
        ok = valid & (col >= 0) & (col < self.size) & (row >= 0) & (row < self.size)
        flat = (row * self.size + col).clamp(0, self.size * self.size - 1)
        # amax: points off the raster write 0 and never clear a marked pixel.
        out.scatter_reduce_(1, flat, ok.to(out.dtype), reduce="amax")

    def render(self) -> torch.Tensor:
        w = self.world
        st, routes, n_l = w.state, w.routes, self.n_l
        n_w = st.x.shape[0]
        n = n_w * n_l
        size, hw = self.size, self.size * self.size
        if n == 0:  # no learned cars (scripted traffic only): no rasters
            return torch.zeros(n_w, n_l, *self.shape, device=st.x.device)
        x, y, h = (getattr(st, k)[:, :n_l].reshape(n) for k in ("x", "y", "heading"))
        c, s = torch.cos(h), torch.sin(h)
        out = torch.empty(n, len(BEV_CHANNELS), size, size, device=x.device)
        out[:, 1:].zero_()  # channel 0 is written whole by the road sampling
        # Road: one affine map from raster to static-road normalised coordinates per ego.
        road = self.road
        kx, ky = 2.0 / (road.w * road.res), 2.0 / (road.h * road.res)
        half = size / 2 * self.res
        f0 = (self.ego_row - size / 2) * self.res
        # Pixel centres in normalised raster coordinates (align_corners=False), u along a row, v down.
        u = self._u.view(1, 1, size)
        v = self._u.view(1, size, 1)
        grid = torch.empty(n, size, size, 2, device=x.device)
        a = (kx * (x - road.x0 + f0 * c) - 1).view(n, 1, 1) - (kx * half * c).view(n, 1, 1) * v
        torch.add(a, -(kx * half * s).view(n, 1, 1) * u, out=grid[..., 0])
        b = (ky * (y - road.y0 + f0 * s) - 1).view(n, 1, 1) - (ky * half * s).view(n, 1, 1) * v
        torch.add(b, (ky * half * c).view(n, 1, 1) * u, out=grid[..., 1])
        img = road.grid.expand(n, -1, -1, -1)
        out[:, 0] = torch.nn.functional.grid_sample(img, grid, mode="bilinear", align_corners=False)[:, 0]
        chan = out.view(n, len(BEV_CHANNELS), hw)
        # Route centreline of each ego, from behind the raster to its top.
        route = st.route[:, :n_l].reshape(n, 1).expand(n, self.route_s.numel())
        s_r = (st.s[:, :n_l].reshape(n, 1) + self.route_s).clamp(min=0.0)
        px, py = routes.sample_xy(route, s_r)
        dx, dy = px - x.view(n, 1), py - y.view(n, 1)
        cf, sf = c.view(n, 1), s.view(n, 1)
        self._stamp(chan[:, 1], dx * cf + dy * sf, -dx * sf + dy * cf, s_r <= routes.length[route])
        # Other vehicles (the observation's nearest neighbours) and the ego, as filled bodies.
        idx, valid = w.observer.neighbors(st)
        k = idx.shape[-1]

        def take(name: str) -> torch.Tensor:
            return getattr(st, name).gather(1, idx.flatten(1)).view(n, k, 1)

        hj = take("heading") - h.view(n, 1, 1)  # bodies drawn directly in the ego frame
        dx, dy = take("x") - x.view(n, 1, 1), take("y") - y.view(n, 1, 1)
        ox = dx * c.view(n, 1, 1) + dy * s.view(n, 1, 1)
        oy = -dx * s.view(n, 1, 1) + dy * c.view(n, 1, 1)
        lu, wv = take("length") * self.body_u, take("width") * self.body_v
        bf = ox + lu * torch.cos(hj) - wv * torch.sin(hj)
        br = oy + lu * torch.sin(hj) + wv * torch.cos(hj)
        vmask = valid.reshape(n, k, 1).expand_as(bf)
        self._stamp(chan[:, 2], bf.reshape(n, -1), br.reshape(n, -1), vmask.reshape(n, -1))
        el, ew = st.length[:, :n_l].reshape(n, 1), st.width[:, :n_l].reshape(n, 1)
        ef, er = el * self.body_u, ew * self.body_v
        self._stamp(chan[:, 3], ef, er, torch.ones_like(ef, dtype=torch.bool))
        return out.view(n_w, n_l, *self.shape)


class BevSet(ObservationSet):
    """``bev``: the raster alone (``kind = "image"``)."""

    kind = "image"

    def __init__(self, cfg: ScenarioConfig, world: WorldView, actions: ActionAdapter | None) -> None:
        super().__init__(cfg, world, actions)
        self.raster = BevRaster(world, cfg.bev_size, cfg.bev_resolution)
        self.image_shape = self.raster.shape
        self.vector_spec = world.spec
        feats = [(c, 0.0, 1.0) for c in BEV_CHANNELS]
        self.spec = set_spec(feats, {"bev": slice(0, len(BEV_CHANNELS))}, self._critic_extra_names)

    def observe(self) -> tuple[Observation, torch.Tensor, torch.Tensor, torch.Tensor]:
        obs, raw, extra, ids = self.world.observe()
        return self.raster.render(), raw, torch.cat([obs, extra], -1), ids


class VectorBevSet(BevSet):
    """``vector+bev``: ``{"vector": default vector, "bev": raster}`` (``kind = "dict"``)."""

    kind = "dict"

    def __init__(self, cfg: ScenarioConfig, world: WorldView, actions: ActionAdapter | None) -> None:
        super().__init__(cfg, world, actions)
        self.spec = self._with_command(world.spec)

    def observe(self) -> tuple[Observation, torch.Tensor, torch.Tensor, torch.Tensor]:
        obs, raw, extra, ids = self.world.observe()
        obs, raw = self._add_command(obs, raw)
        return {"vector": obs, "bev": self.raster.render()}, raw, torch.cat([obs, extra], -1), ids


__all__ = ["BEV_CHANNELS", "BEV_EGO_ROW", "BevRaster", "BevSet", "StaticRoad", "VectorBevSet"]
