"""The highway paper's vector observation (``observation="highway_paper"``)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch

from mazone.core import rss
from mazone.core.observation.default import VectorSet
from mazone.core.observation.observer import feature_table

if TYPE_CHECKING:
    from mazone.core.actions.base import ActionAdapter
    from mazone.core.config import ScenarioConfig
    from mazone.core.protocols import WorldView

MARKERS = 4
"""Lane markers in the highway-paper observation: two on each side of the ego's lane centre."""
MARKER_RANGE = 150.0
"""Sensing range of a lane marker [m]."""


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

    def __init__(self, cfg: ScenarioConfig, world: WorldView, actions: ActionAdapter | None) -> None:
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


__all__ = ["HighwayPaperSet"]
