"""The CarIntersect paper's vector observation (``observation="carintersect"``)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch

from mazone.core.config import ScenarioConfig
from mazone.core.observation.bev import StaticRoad
from mazone.core.observation.default import VectorSet

if TYPE_CHECKING:
    from mazone.core.actions.base import ActionAdapter
    from mazone.core.protocols import WorldView

FINISH_DISTANCE = 5.0
"""``finish_sensor``: a car point closer than this to the goal along the route [m]."""
RADAR_RANGE = 60.0
"""``car_radar`` distance normalisation [m]."""
WHEEL_BASE_FRACTION = 0.35
"""Wheel centres at ``+-WHEEL_BASE_FRACTION * length`` along the car and ``+-width / 2`` across."""


class CarIntersectSet(VectorSet):
    """The CarIntersect paper's vector features (section 4.3), groups chosen by ``carintersect_features``.

    Coordinates are in the world frame (ranges: the road's extent); angles as (value, sin, cos);
    car points are the hull centre and four wheels. ``track_sensor``: all car points within half a
    lane width of the car's route; ``road_sensor``: all car points on some lane (static road
    raster); ``finish_sensor``: a car point within :data:`FINISH_DISTANCE` of the goal;
    ``cross_road_sensor``: a car point past the stop line inside the intersection;
    ``collide_sensor``: the car overlapped another in the last step; ``checkpoint_sensor``: the
    next checkpoint (:mod:`mazone.core.rewards.paper_terms`) in the ego frame [m]; ``car_radar_N``: the
    N nearest cars, each (present, distance / 60 m, sin / cos of the bearing, sin / cos of the
    angle between the velocity vectors); ``time``: sin t, sin 2t, sin 3t of the car's age in steps.
    """

    def __init__(self, cfg: ScenarioConfig, world: WorldView, actions: ActionAdapter | None) -> None:
        super().__init__(cfg, world, actions)
        groups = tuple(cfg.carintersect_features)
        self.groups = groups
        self.road = StaticRoad(world)
        xmin, xmax, ymin, ymax = world.scenario.extent
        vmax = 2 * world.scenario.speed_scale
        from mazone.core.rewards.paper_terms import CHECKPOINTS

        trip = float((world.routes.arrive_s - world.routes.spawn_s).max())
        cp = trip / CHECKPOINTS * 2.0
        feats: list[tuple[str, float, float]] = []
        layout: dict[str, slice] = {}
        rng = {
            "hull_position": [("hull_x", xmin, xmax), ("hull_y", ymin, ymax)],
            "hull_angle": [("hull_angle", -math.pi, math.pi), ("hull_angle_sin", -1, 1), ("hull_angle_cos", -1, 1)],
            "car_speed": [("car_speed_x", -vmax, vmax), ("car_speed_y", -vmax, vmax)],
            "wheels_positions": [
                (f"wheel_{w}_{c}", lo, hi)
                for w in ("front_left", "front_right", "rear_left", "rear_right")
                for c, lo, hi in (("x", xmin, xmax), ("y", ymin, ymax))
            ],
            "track_sensor": [("track_sensor", 0, 1)],
            "road_sensor": [("road_sensor", 0, 1)],
            "finish_sensor": [("finish_sensor", 0, 1)],
            "cross_road_sensor": [("cross_road_sensor", 0, 1)],
            "collide_sensor": [("collide_sensor", 0, 1)],
            "checkpoint_sensor": [("checkpoint_x", -cp, cp), ("checkpoint_y", -cp, cp)],
            "time": [("time_sin_t", -1, 1), ("time_sin_2t", -1, 1), ("time_sin_3t", -1, 1)],
        }
        radar = ("present", 0, 1), ("distance", 0, 1), ("bearing_sin", -1, 1), ("bearing_cos", -1, 1)
        radar += (("velocity_angle_sin", -1, 1), ("velocity_angle_cos", -1, 1))
        for n in (1, 2, 3):
            rng[f"car_radar_{n}"] = [(f"car_radar_{n}_{k}_{f}", lo, hi) for k in range(n) for f, lo, hi in radar]
        for g in groups:
            layout[g] = slice(len(feats), len(feats) + len(rng[g]))
            feats.extend((name, float(lo), float(hi)) for name, lo, hi in rng[g])
        self._finish_spec(feats, layout)

    def _points(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Hull centre and wheel centres ``[W, L, 5, 2]`` in the world, and in the car frame."""
        x, y, h = self._learned("x"), self._learned("y"), self._learned("heading")
        length, width = self._learned("length"), self._learned("width")
        fx = WHEEL_BASE_FRACTION * length
        fy = width / 2
        zero = torch.zeros_like(fx)
        lx = torch.stack([zero, fx, fx, -fx, -fx], -1)
        ly = torch.stack([zero, -fy, fy, -fy, fy], -1)
        c, s = torch.cos(h).unsqueeze(-1), torch.sin(h).unsqueeze(-1)
        wx = x.unsqueeze(-1) + lx * c - ly * s
        wy = y.unsqueeze(-1) + lx * s + ly * c
        return torch.stack([wx, wy], -1), torch.stack([lx, ly], -1)

    def _vector(self) -> torch.Tensor:
        w = self.world
        st, routes, n_l = w.state, w.routes, self.n_l
        x, y, h, v = self._learned("x"), self._learned("y"), self._learned("heading"), self._learned("speed")
        s, route = self._learned("s"), self._learned("route")
        pts, local = self._points()
        parts: dict[str, torch.Tensor] = {}
        need = set(self.groups)
        parts["hull_position"] = torch.stack([x, y], -1)
        parts["hull_angle"] = torch.stack([h, torch.sin(h), torch.cos(h)], -1)
        parts["car_speed"] = torch.stack([v * torch.cos(h), v * torch.sin(h)], -1)
        parts["wheels_positions"] = pts[..., 1:, :].flatten(-2)
        he = self._learned("heading_err")
        lat_pts = self._learned("lateral").unsqueeze(-1) + local[..., 0] * torch.sin(he).unsqueeze(-1)
        lat_pts = lat_pts + local[..., 1] * torch.cos(he).unsqueeze(-1)
        s_pts = s.unsqueeze(-1) + local[..., 0] * torch.cos(he).unsqueeze(-1)
        half_w = 0.5 * routes.gather(routes.width, route, routes.point_index(s))
        parts["track_sensor"] = (lat_pts.abs() <= half_w.unsqueeze(-1)).all(-1, keepdim=True).float()
        if "road_sensor" in need:
            parts["road_sensor"] = (self.road.lookup(pts) > 0.5).all(-1, keepdim=True).float()
        goal = self._learned("goal_s")
        parts["finish_sensor"] = ((goal.unsqueeze(-1) - s_pts) < FINISH_DISTANCE).any(-1, keepdim=True).float()
        stop = routes.stop_s[route]
        inside = torch.isfinite(stop).unsqueeze(-1) & (s_pts > stop.unsqueeze(-1))
        inside &= s_pts < (routes.arrive_s[route] - 25.0).unsqueeze(-1)
        parts["cross_road_sensor"] = inside.any(-1, keepdim=True).float()
        parts["collide_sensor"] = w.hit[:, :n_l].unsqueeze(-1).float()
        if "checkpoint_sensor" in need:
            from mazone.core.rewards.paper_terms import CHECKPOINTS

            start = self._learned("start_s")
            trip = (goal - start).clamp(min=1.0)
            k = ((s - start) / trip * CHECKPOINTS).floor().clamp(0, CHECKPOINTS - 1) + 1
            cp, _ = routes.sample(route, start + trip * k / CHECKPOINTS)
            dx, dy = cp[..., 0] - x, cp[..., 1] - y
            c, sn = torch.cos(h), torch.sin(h)
            parts["checkpoint_sensor"] = torch.stack([dx * c + dy * sn, -dx * sn + dy * c], -1)
        radars = [g for g in self.groups if g.startswith("car_radar_")]
        if radars:
            idx, valid = w.observer.neighbors(st)
            n_max = max(int(g[-1]) for g in radars)
            idx, valid = idx[..., :n_max], valid[..., :n_max]
            dx = self._take(idx, "x") - x.unsqueeze(-1)
            dy = self._take(idx, "y") - y.unsqueeze(-1)
            bearing = torch.atan2(dy, dx) - h.unsqueeze(-1)
            vel = self._take(idx, "heading") - h.unsqueeze(-1)
            dist = (torch.hypot(dx, dy) / RADAR_RANGE).clamp(max=1.0)
            rad = torch.stack(
                [torch.ones_like(dist), dist, torch.sin(bearing), torch.cos(bearing), torch.sin(vel), torch.cos(vel)],
                -1,
            )
            rad = rad * valid.unsqueeze(-1)
            for g in radars:
                parts[g] = rad[..., : int(g[-1]), :].flatten(-2)
        t = self._learned("age").float()
        parts["time"] = torch.stack([torch.sin(t), torch.sin(2 * t), torch.sin(3 * t)], -1)
        return torch.cat([parts[g] for g in self.groups], -1)


__all__ = ["CarIntersectSet"]
