"""The highway paper's Maneuver agent (``maneuver``): lane maneuvers with an RSS safety mask."""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import gymnasium
import torch

from mazone.core import rss
from mazone.core.actions.base import learned_view
from mazone.core.actions.meta import LaneActions
from mazone.core.control.idm import idm_free, idm_interaction
from mazone.core.tensor_ops import INF

if TYPE_CHECKING:
    from mazone.core.protocols import WorldView

MANEUVER_NAMES = (
    "follow_lane",
    "prepare_lane_change_left",
    "prepare_lane_change_right",
    "lane_change_left",
    "lane_change_right",
    "abort",
)
"""The highway paper's Maneuver agent actions (index order)."""


class ManeuverActions(LaneActions):
    """The highway paper's Maneuver agent with an RSS safety mask.

    Actions (:data:`MANEUVER_NAMES`): ``follow_lane`` (keep the current target lane; a lane change in
    progress continues), ``prepare_lane_change_left/right`` (keep the lane, and match the gap of the
    lane on that side: the acceleration is also bounded by IDM behind that lane's leader),
    ``lane_change_left/right`` (target the lane on that side), ``abort`` (return to the lane the
    current lane change started from). Longitudinal control is the scripted cars' IDM (with their
    right-of-way and emergency braking); lateral control the scripted lane controller.

    Mask (:meth:`action_mask`, from :func:`mazone.core.rss.side_safety`): ``follow_lane`` always;
    ``prepare`` when the lane exists; ``lane_change`` when no lane change is in progress and the
    change is RSS-safe; ``abort`` when a lane change is in progress and the RSS longitudinal
    distances to the leader and follower in the origin lane hold. A masked action that is sent anyway
    is executed as ``follow_lane``.
    """

    state_fields: ClassVar[tuple[str, ...]] = (*LaneActions.state_fields, "executed")

    name = "maneuver"
    discrete = True

    def __init__(self, world: WorldView, params: rss.RSSParams | None = None) -> None:
        super().__init__(world)
        self.rss = params or rss.RSSParams()
        self.executed = torch.zeros_like(self.target)
        """``[W, L]`` the maneuver executed in the last step (a masked request becomes ``follow_lane``)."""

    def _make_space(self) -> gymnasium.Space:
        return gymnasium.spaces.Discrete(6)

    def safety(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(safe_left, safe_right)`` ``[W, L]`` lane changes RSS-safe in the current state."""
        w = self.world
        nb = rss.learned_neighbors(w.state, self.num_learned)
        return rss.side_safety(w.state, w.routes, self.lane_neighbors, nb, self.num_learned, self.rss)

    def action_mask(self) -> torch.Tensor:
        self.sync()
        self._settle()
        safe_l, safe_r = self.safety()
        changing = self.target != self.origin
        has_l, has_r = self._side_route(0) >= 0, self._side_route(1) >= 0
        w = self.world
        nb = rss.learned_neighbors(w.state, self.num_learned)
        back = rss.lane_gaps(w.state, w.routes, self.origin, nb, self.num_learned)
        v = w.state.speed[:, : self.num_learned]
        abort = changing & back.safe(v, self.rss)
        return torch.stack(
            [
                torch.ones_like(has_l),
                has_l,
                has_r,
                has_l & safe_l & ~changing,
                has_r & safe_r & ~changing,
                abort,
            ],
            -1,
        )

    def _command(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mask = self.action_mask()
        actions = torch.where(mask.gather(-1, actions.unsqueeze(-1)).squeeze(-1), actions, torch.zeros_like(actions))
        for side, code in ((0, 3), (1, 4)):  # lane_change_left, lane_change_right
            cand = self._side_route(side)
            go = actions == code
            self.origin.copy_(torch.where(go, self.world.state.route[:, : self.num_learned], self.origin))
            self.target.copy_(torch.where(go, cand, self.target))
        self.target.copy_(torch.where(actions == 5, self.origin, self.target))
        w = self.world
        n_l = self.num_learned
        accel = w.ctl.accel[:, :n_l]
        prep = (actions == 1) | (actions == 2)
        if bool(prep.any()):
            side_route = torch.where(actions == 1, self._side_route(0), self._side_route(1))
            nb = rss.learned_neighbors(w.state, n_l)
            gaps = rss.lane_gaps(w.state, w.routes, side_route, nb, n_l)
            sub = learned_view(w.state, n_l)
            v_des = sub.v0 * w.routes.gather(w.routes.speed_limit, sub.route, w.routes.point_index(sub.s))
            d = gaps.gap_front + sub.length  # centre distance for IDM (two half lengths)
            a_gap = idm_free(sub.speed, v_des, w.params) - idm_interaction(
                sub.speed, sub.speed - gaps.v_front, d, sub.time_wanted, w.params.distance_wanted, w.params
            )
            a_gap = torch.where(gaps.gap_front < INF / 2, a_gap, accel)
            a_gap = torch.maximum(a_gap.clamp(-w.params.brake_max, w.params.acc_max), -sub.speed.clamp(min=0) / w.dt)
            accel = torch.where(prep & (side_route >= 0), torch.minimum(accel, a_gap), accel)
        self.executed = actions
        return accel, self.lane_steer(self.target)


__all__ = ["MANEUVER_NAMES", "ManeuverActions"]
