"""Observation sets (``observation``) beyond the default vector, batched over ``[W, L]`` learned slots.

| ``observation`` | per agent | features |
|---|---|---|
| ``default`` | ``Box(-1, 1, (F,))`` | :mod:`mazone.core.observation` |
| ``carintersect`` | ``Box(-1, 1, (F,))`` | CarIntersect's vector features (groups: ``carintersect_features``) |
| ``highway_paper`` | ``Box(-1, 1, (F,))`` | the highway paper's ego / object / lane-marker vectors |
| ``bev`` | ``Box(0, 1, (4, H, W))`` | top-down raster: road, route, other vehicles, ego |
| ``vector+bev`` | ``Dict(vector=Box, bev=Box)`` | the default vector and the raster |

Every vector feature has a declared raw range ``[low, high]`` in physical units and is normalised
as ``obs = 2 (raw - low) / (high - low) - 1`` (clipped to ``[-1, 1]``); the raw ("real") values are
returned beside it (``VectorEnv.raw_observation()``). Image sets report the raw values of the
default vector. ``feature_names`` / ``observation_layout`` name every vector entry (for a ``bev``
set, the channels: ``bev_road`` ... with layout ``{"bev": slice(0, 4)}``).

The raster is ego-centred and heading-up: the ego sits :data:`BEV_EGO_ROW` of the way down the
image, one pixel is ``bev_resolution`` metres, columns grow to the ego's right. The road channel
is sampled (one affine map per ego, ``grid_sample``) from a static raster of every route's lane
area built once per world; route, vehicles and ego are stamped by scattering points sampled over
the route centreline and the car bodies. Everything runs on the world's device.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from mazone.core import rss
from mazone.core.observation import ObservationSpec, feature_table

CARINTERSECT_FEATURES = (
    "hull_position",
    "hull_angle",
    "car_speed",
    "wheels_positions",
    "track_sensor",
    "road_sensor",
    "finish_sensor",
    "cross_road_sensor",
    "collide_sensor",
    "checkpoint_sensor",
    "car_radar_1",
    "car_radar_2",
    "car_radar_3",
    "time",
)
"""Selectable feature groups of the ``carintersect`` observation (``carintersect_features``)."""
CARINTERSECT_DEFAULT = tuple(g for g in CARINTERSECT_FEATURES if g not in ("car_radar_1", "car_radar_2"))
"""Groups of the ``carintersect`` set when ``carintersect_features`` is not given (one radar)."""
FINISH_DISTANCE = 5.0
"""``finish_sensor``: a car point closer than this to the goal along the route [m]."""
RADAR_RANGE = 60.0
"""``car_radar`` distance normalisation [m]."""
WHEEL_BASE_FRACTION = 0.35
"""Wheel centres at ``+-WHEEL_BASE_FRACTION * length`` along the car and ``+-width / 2`` across."""
BEV_CHANNELS = ("bev_road", "bev_route", "bev_vehicles", "bev_ego")
BEV_EGO_ROW = 0.75
"""Ego position down the raster (0 top, 1 bottom) [-]: it sees three times farther ahead than behind."""
STATIC_RESOLUTION = 0.5
"""Resolution of the static road raster [m/px]."""
MARKERS = 4
"""Lane markers in the highway-paper observation: two on each side of the ego's lane centre."""
MARKER_RANGE = 150.0
"""Sensing range of a lane marker [m]."""
MANEUVER_COUNT = 6


def _spec(feats: list[tuple[str, float, float]], layout: dict[str, slice], critic: tuple[str, ...]) -> ObservationSpec:
    names = tuple(f[0] for f in feats)
    return ObservationSpec(
        names=names,
        low=np.array([f[1] for f in feats], dtype=np.float32),
        high=np.array([f[2] for f in feats], dtype=np.float32),
        layout=layout,
        critic_names=names + critic,
    )


class ObservationSet:
    """The default vector observation; subclasses replace :meth:`_vector` or add an image.

    Attributes:
        kind: ``"vector"``, ``"image"`` or ``"dict"``.
        spec: names / ranges / layout of the vector part (or the raster channels for ``image``).
        image_shape: ``(C, H, W)`` of the raster, or ``None``.
    """

    kind = "vector"

    def __init__(self, cfg: Any, world: Any, actions: Any) -> None:
        self.cfg = cfg
        self.world = world
        self.actions = actions
        self.n_l = world.num_learned
        self.device = world.device
        self.image_shape: tuple[int, int, int] | None = None
        self._critic_extra_names = world.spec.critic_names[len(world.spec.names) :]
        with_vector = actions is not None and self.kind != "image"
        self._command = list(actions.command_features()) if with_vector else []
        """The action adapter's command features, appended to the vector as its ``"command"`` group
        (an image set has no vector part)."""
        lo = [f[1] for f in self._command]
        hi = [f[2] for f in self._command]
        self._cmd_low = torch.tensor(lo, device=self.device)
        self._cmd_scale = torch.tensor([2.0 / (b - a) for a, b in zip(lo, hi, strict=True)], device=self.device)
        self.spec = self._with_command(world.spec)

    def _with_command(self, spec: ObservationSpec) -> ObservationSpec:
        """``spec`` with the command group appended (``spec`` itself when there is none)."""
        if not self._command:
            return spec
        n = len(spec.names)
        feats = list(zip(spec.names, spec.low.tolist(), spec.high.tolist(), strict=True)) + self._command
        layout = {**spec.layout, "command": slice(n, n + len(self._command))}
        return _spec(feats, layout, self._critic_extra_names)

    def _add_command(self, obs: torch.Tensor, raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Append the command group to normalised and raw vectors ``[W, L, F]``."""
        if not self._command:
            return obs, raw
        cmd = self.actions.command_state()
        return torch.cat([obs, self._normalize_command(cmd)], -1), torch.cat([raw, cmd], -1)

    def command_baseline(self, speed: float) -> torch.Tensor:
        """The normalised command group ``[C]`` of the "empty road" baseline: target speed
        ``speed``, no lane change (empty without a command group)."""
        cmd = torch.tensor([speed if f[0].endswith("speed") else 0.0 for f in self._command], device=self.device)
        return self._normalize_command(cmd)

    def _normalize_command(self, cmd: torch.Tensor) -> torch.Tensor:
        return ((cmd - self._cmd_low) * self._cmd_scale - 1.0).clamp(-1.0, 1.0)

    def _finish_spec(self, feats: list[tuple[str, float, float]], layout: dict[str, slice]) -> None:
        self.spec = self._with_command(_spec(feats, layout, self._critic_extra_names))
        n = len(feats)
        self._low = torch.as_tensor(self.spec.low[:n], device=self.device)
        self._scale = torch.as_tensor(2.0 / (self.spec.high[:n] - self.spec.low[:n]), device=self.device)

    def normalize(self, raw: torch.Tensor) -> torch.Tensor:
        return ((raw - self._low) * self._scale - 1.0).clamp(-1.0, 1.0)

    def reset(self) -> None:
        """Called after the world was reset."""

    def after_step(self) -> None:
        """Called after every world step."""

    def observe(self) -> tuple[Any, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(obs, raw [W, L, F], critic [W, L, Fc], neighbor_ids [W, L, K])``.

        ``obs`` is ``[W, L, F]`` (vector), ``[W, L, C, H, W]`` (image) or a dict of both; ``critic``
        is the full critic input (the vector observation plus the engine's privileged features).
        Without a command group ``obs`` is a view of ``critic`` (no concatenation copy).
        """
        if not self._command:
            critic, raw, ids = self.world.observe_joint()
            return critic[..., : self.spec.size], raw, critic, ids
        obs, raw, extra, ids = self.world.observe()
        obs, raw = self._add_command(obs, raw)
        return obs, raw, torch.cat([obs, extra], -1), ids


class VectorSet(ObservationSet):
    """A vector set computed from the state (:meth:`_vector` returns raw ``[W, L, F]``)."""

    def observe(self) -> tuple[Any, torch.Tensor, torch.Tensor, torch.Tensor]:
        _, _, extra, ids = self.world.observe()
        raw = self._vector()
        obs = self.normalize(raw)
        obs, raw = self._post(obs, raw)
        obs, raw = self._add_command(obs, raw)
        return obs, raw, torch.cat([obs, extra], -1), ids

    def _vector(self) -> torch.Tensor:
        raise NotImplementedError

    def _post(self, obs: torch.Tensor, raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return obs, raw

    def _learned(self, name: str) -> torch.Tensor:
        return getattr(self.world.state, name)[:, : self.n_l]

    def _take(self, idx: torch.Tensor, name: str) -> torch.Tensor:
        t = getattr(self.world.state, name)
        return t.gather(1, idx.flatten(1)).view_as(idx)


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

    def __init__(self, cfg: Any, world: Any, actions: Any) -> None:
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


class HighwayPaperSet(VectorSet):
    """The highway paper's observation (section 4.1): ego, objects, lane markers, in the lane frame.

    - ``ego``: ``ego_vel_s`` [m/s], ``ego_vel_s_limit_exec`` (v / speed limit), ``ego_acc_s``
      [m/s^2], ``ego_last_action`` (the previous action: index for discrete action types, first
      component for continuous ones), ``ego_pos_d`` (lateral offset [m]), ``ego_vel_d`` [m/s],
      ``ego_acc_d`` [m/s^2], ``ego_rot`` (heading relative to the lane [rad]), ``ego_safe_left`` /
      ``ego_safe_right`` (RSS lane-change safety, :func:`mazone.core.rss.side_safety`).
    - ``object_k`` (K nearest within ``neighbor_radius``): ``presence``, ``pos_s``, ``pos_d`` [m],
      ``vel_s``, ``vel_d`` [m/s], ``acc_s``, ``acc_d`` [m/s^2] relative to the ego in its lane frame,
      ``rot`` (heading relative to the lane [rad]), ``width``, ``length`` [m].
    - ``marker_m`` (the 2 lines left and the 2 right of the ego's lane centre): ``type`` (0 none, 1
      dashed, 2 road edge), ``curvature`` [1/m], ``rotation`` (line heading relative to the ego
      [rad]), ``range`` (visible length ahead [m]), ``lateral`` (signed distance to the line [m],
      positive right).
    """

    def __init__(self, cfg: Any, world: Any, actions: Any) -> None:
        super().__init__(cfg, world, actions)
        sd = world.scenario
        v_top = float(world.routes.speed_limit.max())
        vr = 2 * sd.speed_scale
        n_act = actions.num_actions
        last = (0.0, float(n_act - 1)) if n_act else (-1.0, 1.0)
        lat = sd.off_road_lateral
        feats, layout, group = feature_table()

        group(
            "ego",
            [
                ("ego_vel_s", 0.0, 1.3 * v_top),
                ("ego_vel_s_limit_exec", 0.0, 1.5),
                ("ego_acc_s", -8.0, 8.0),
                ("ego_last_action", *last),
                ("ego_pos_d", -lat, lat),
                ("ego_vel_d", -4.0, 4.0),
                ("ego_acc_d", -4.0, 4.0),
                ("ego_rot", -math.pi / 4, math.pi / 4),
                ("ego_safe_left", 0.0, 1.0),
                ("ego_safe_right", 0.0, 1.0),
            ],
        )
        r = cfg.neighbor_radius
        self.obj_feats = ("presence", "pos_s", "pos_d", "vel_s", "vel_d", "acc_s", "acc_d", "rot", "width", "length")
        obj_rng = {
            "presence": (0, 1),
            "pos_s": (-r, r),
            "pos_d": (-r, r),
            "vel_s": (-vr, vr),
            "vel_d": (-vr, vr),
            "acc_s": (-16, 16),
            "acc_d": (-16, 16),
            "rot": (-math.pi, math.pi),
            "width": (0, 4),
            "length": (0, 20),
        }
        for k in range(cfg.num_neighbors):
            group(f"object_{k}", [(f"object_{k}_{f}", *map(float, obj_rng[f])) for f in self.obj_feats])
        mk = {"type": (0, 2), "curvature": (-0.2, 0.2), "rotation": (-math.pi / 4, math.pi / 4)}
        mk.update({"range": (0, MARKER_RANGE), "lateral": (-3 * 4.0, 3 * 4.0)})
        for m in range(MARKERS):
            group(f"marker_{m}", [(f"marker_{m}_{f}", *map(float, rng)) for f, rng in mk.items()])
        self._finish_spec(feats, layout)
        self.rss = rss.RSSParams()

    def _vector(self) -> torch.Tensor:
        w = self.world
        st, routes, n_l = w.state, w.routes, self.n_l
        x, y, v, a = self._learned("x"), self._learned("y"), self._learned("speed"), self._learned("accel")
        s, route, he = self._learned("s"), self._learned("route"), self._learned("heading_err")
        pidx = routes.point_index(s)
        rh = routes.gather(routes.heading, route, pidx)
        curv = routes.gather(routes.curvature, route, pidx)
        limit = routes.gather(routes.speed_limit, route, pidx).clamp(min=0.1)
        length = self._learned("length")
        beta = torch.atan(0.5 * torch.tan(self._learned("steer")))
        yaw_rate = v * torch.sin(beta) / (length / 2)
        vel_d = v * torch.sin(he)
        acc_d = a * torch.sin(he) + v * torch.cos(he) * (yaw_rate - v * curv)
        nb = rss.learned_neighbors(st, n_l)
        safe_l, safe_r = rss.side_safety(st, routes, w.scenario.lane_neighbors, nb, n_l, self.rss)
        ego = torch.stack(
            [
                v * torch.cos(he),
                v / limit,
                a,
                self.actions.last,
                self._learned("lateral"),
                vel_d,
                acc_d,
                he,
                safe_l.float(),
                safe_r.float(),
            ],
            -1,
        )
        idx, valid = w.observer.neighbors(st)
        c, sn = torch.cos(rh).unsqueeze(-1), torch.sin(rh).unsqueeze(-1)
        dx, dy = self._take(idx, "x") - x.unsqueeze(-1), self._take(idx, "y") - y.unsqueeze(-1)
        hj = self._take(idx, "heading") - rh.unsqueeze(-1)
        vj, aj = self._take(idx, "speed"), self._take(idx, "accel")
        ego_vs, ego_as = (v * torch.cos(he)).unsqueeze(-1), (a * torch.cos(he)).unsqueeze(-1)
        obj = torch.stack(
            [
                torch.ones_like(dx),
                dx * c + dy * sn,
                -dx * sn + dy * c,
                vj * torch.cos(hj) - ego_vs,
                vj * torch.sin(hj) - vel_d.unsqueeze(-1),
                aj * torch.cos(hj) - ego_as,
                aj * torch.sin(hj) - (a * torch.sin(he)).unsqueeze(-1),
                torch.atan2(torch.sin(hj), torch.cos(hj)),
                self._take(idx, "width"),
                self._take(idx, "length"),
            ],
            -1,
        )
        obj = obj * valid.unsqueeze(-1)
        lane_w = routes.gather(routes.width, route, pidx)
        lane_nb = w.scenario.lane_neighbors
        if lane_nb is not None:
            left, right = lane_nb[route, 0], lane_nb[route, 1]
            left2 = torch.where(left >= 0, lane_nb[left.clamp(min=0), 0], -1)
            right2 = torch.where(right >= 0, lane_nb[right.clamp(min=0), 1], -1)
            has = [
                left >= 0,
                torch.ones_like(left, dtype=torch.bool),
                torch.ones_like(left, dtype=torch.bool),
                right >= 0,
            ]
            dashed = [left2 >= 0, left >= 0, right >= 0, right2 >= 0]
        else:
            t = torch.ones_like(route, dtype=torch.bool)
            has = [~t, t, t, ~t]
            dashed = [~t, ~t, ~t, ~t]
        offsets = (-1.5, -0.5, 0.5, 1.5)
        vis = (routes.length[route] - s).clamp(0.0, MARKER_RANGE)
        lat = self._learned("lateral")
        markers = []
        for m in range(MARKERS):  # four lane lines, not a loop over cars
            kind = torch.where(dashed[m], 1.0, 2.0) * has[m]
            line = torch.stack([kind, curv, -he, vis, offsets[m] * lane_w - lat], -1)
            markers.append(line * has[m].unsqueeze(-1))
        return torch.cat([ego, obj.flatten(-2), torch.cat(markers, -1)], -1)

    def baseline(self) -> torch.Tensor:
        """The paper's "empty road" attribution baseline ``[F]``: the middle lane of a three-lane road
        with no other vehicles, the ego at the speed limit with zero acceleration, both lane changes
        safe, previous action 0."""
        names = list(self.spec.names)[: self.spec.size - len(self._command)]
        raw = torch.zeros(len(names), device=self.device)
        limit = float(self.world.routes.speed_limit.max())
        raw[names.index("ego_vel_s")] = limit
        raw[names.index("ego_vel_s_limit_exec")] = 1.0
        raw[names.index("ego_safe_left")] = 1.0
        raw[names.index("ego_safe_right")] = 1.0
        lane_w = float(self.world.routes.width.max())
        for m, off in enumerate((-1.5, -0.5, 0.5, 1.5)):
            raw[names.index(f"marker_{m}_type")] = 1.0 if m in (1, 2) else 2.0
            raw[names.index(f"marker_{m}_range")] = MARKER_RANGE
            raw[names.index(f"marker_{m}_lateral")] = off * lane_w
        obs, _ = self._post(self.normalize(raw).unsqueeze(0), raw.unsqueeze(0))
        if self._command:  # the command at the speed limit, no lane change
            obs = torch.cat([obs, self.command_baseline(limit).unsqueeze(0)], -1)
        return obs[0]

    def _post(self, obs: torch.Tensor, raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # Absent objects / markers: all zeros, presence (type) at its "none" value -1.
        f_o = len(self.obj_feats)
        start = self.spec.layout["object_0"].start
        k = self.cfg.num_neighbors
        o = obs[..., start : start + k * f_o].view(*obs.shape[:-1], k, f_o)
        empty = raw[..., start : start + k * f_o].view(*raw.shape[:-1], k, f_o)[..., 0] < 0.5
        o.masked_fill_(empty.unsqueeze(-1), 0.0)
        o[..., 0].masked_fill_(empty, -1.0)
        m0 = self.spec.layout["marker_0"].start
        mk = obs[..., m0:].view(*obs.shape[:-1], MARKERS, 5)
        none = raw[..., m0:].view(*raw.shape[:-1], MARKERS, 5)[..., 0] < 0.5
        mk.masked_fill_(none.unsqueeze(-1), 0.0)
        mk[..., 0].masked_fill_(none, -1.0)
        return obs, raw


class StaticRoad:
    """A raster of every route's lane area over the road's extent (1 on the road), on the device."""

    def __init__(self, world: Any, resolution: float = STATIC_RESOLUTION, margin: float = 10.0) -> None:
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

    def __init__(self, world: Any, size: int, resolution: float) -> None:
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

    def __init__(self, cfg: Any, world: Any, actions: Any) -> None:
        super().__init__(cfg, world, actions)
        self.raster = BevRaster(world, cfg.bev_size, cfg.bev_resolution)
        self.image_shape = self.raster.shape
        self.vector_spec = world.spec
        feats = [(c, 0.0, 1.0) for c in BEV_CHANNELS]
        self.spec = _spec(feats, {"bev": slice(0, len(BEV_CHANNELS))}, self._critic_extra_names)

    def observe(self) -> tuple[Any, torch.Tensor, torch.Tensor, torch.Tensor]:
        obs, raw, extra, ids = self.world.observe()
        return self.raster.render(), raw, torch.cat([obs, extra], -1), ids


class VectorBevSet(BevSet):
    """``vector+bev``: ``{"vector": default vector, "bev": raster}`` (``kind = "dict"``)."""

    kind = "dict"

    def __init__(self, cfg: Any, world: Any, actions: Any) -> None:
        super().__init__(cfg, world, actions)
        self.spec = self._with_command(world.spec)

    def observe(self) -> tuple[Any, torch.Tensor, torch.Tensor, torch.Tensor]:
        obs, raw, extra, ids = self.world.observe()
        obs, raw = self._add_command(obs, raw)
        return {"vector": obs, "bev": self.raster.render()}, raw, torch.cat([obs, extra], -1), ids


SETS: dict[str, type[ObservationSet]] = {
    "default": ObservationSet,
    "carintersect": CarIntersectSet,
    "highway_paper": HighwayPaperSet,
    "bev": BevSet,
    "vector+bev": VectorBevSet,
}
"""``observation`` -> observation set class."""


def make_observation_set(cfg: Any, world: Any, actions: Any) -> ObservationSet:
    """The observation set of ``cfg.observation``."""
    if cfg.observation not in SETS:
        raise ValueError(f"observation {cfg.observation!r} is not valid; choose one of {sorted(SETS)}")
    return SETS[cfg.observation](cfg, world, actions)


__all__ = ["BEV_CHANNELS", "CARINTERSECT_FEATURES", "SETS", "ObservationSet", "StaticRoad", "make_observation_set"]
