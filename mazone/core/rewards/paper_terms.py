"""The seed papers' reward terms, computed in batch for the learned slots ``[W, L]``.

Every term is >= 0 (the highway paper's convention: the weight's sign says reward or penalty) and
is computed on the state after the step, from a :class:`Before` snapshot taken before it.

Highway paper (Eq. 2, Eq. 3), speeds relative to the lane's speed limit ``v_lim``:

- ``speed_ex``: ``v / v_lim``; ``speed_ex_cube``: ``(v / v_lim)^3``.
- ``acc_sq``: ``a^2`` [m^2/s^4]; ``neg_acc_sq``: ``min(a, 0)^2``; ``jerk_abs``: ``|da/dt|`` [m/s^3].
- ``rss_violation``: 1 when the bumper gap to the leader on the car's lane is below the RSS
  longitudinal distance (:func:`mazone.core.rss.safe_longitudinal_distance`).
- ``terminal``: 1 on a collision, leaving the road, or speeding above
  :data:`TERMINAL_SPEED_FACTOR` ``v_lim`` (speeding is penalised, it does not end the episode).
- ``yield_violation`` (mazone): 1 on the step a car that the right-of-way logic
  (:func:`mazone.core.control.right_of_way.right_of_way`: the rule the scripted cars obey, observed as
  ``road_must_yield``) held at its stop line gets too close or too fast to stop there: it runs the
  hold instead of waiting for its turn (a car whose conflict clears is still able to stop).
- ``maneuver_change``: 1 when the action differs from the previous one (discrete: the index;
  continuous: the first component).
- ``right_lane_available``: 1 when there is a lane on the right and changing to it is RSS-safe.
- ``overtaken_right``: 1 when a car on the lane to the right, within :data:`SIDE_RANGE` m
  ahead or behind, is faster than the ego by more than :data:`FASTER_MARGIN` m/s.
- ``overtaking``: number of cars on the lane to the right that the ego passed this step (their
  relative arc length changed sign).

CarIntersect: ``checkpoint``: checkpoints passed this step; :data:`CHECKPOINTS` - 1 checkpoints
are evenly spaced along the trip (start to goal), the last point is the finish (``arrived``).

CARLA paper (Tables I-V; Tables II and III are empty in the source text and reconstructed from its
discussion: experiment 2 rewarded every step without a collision, experiment 3 rewarded driving at
50 km/h, which the agent gamed by circling). The paper's 25 km/h and 50 km/h are scaled to our maps
as :data:`CARLA_LOW` and :data:`CARLA_HIGH` times the lane's speed limit (50 km/h is the speed limit
of CARLA's towns); its "0.4 km / 0.8 km closer to the destination over the last timestep" becomes
progress along the route at :data:`CARLA_LOW` / :data:`CARLA_HIGH` times the speed limit:

- ``alive``: 1 on every step of the car.
- ``speed_low_in_lane``: 1 when ``CARLA_LOW v_lim <= v < CARLA_HIGH v_lim`` in the lane
  (``|lateral| <`` half the lane width and ``|heading error| <`` :data:`IN_LANE_HEADING`).
- ``speed_high_in_lane``: 1 when ``v >= CARLA_HIGH v_lim`` in the lane; ``speed_high``: the same
  anywhere (experiment 3).
- ``closer_small`` / ``closer_large``: 1 when the route progress this step is at least
  ``CARLA_LOW`` / ``CARLA_HIGH`` ``v_lim dt`` (exclusive tiers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from mazone.core import rss

if TYPE_CHECKING:
    from mazone.core.neighbors import Neighbors
    from mazone.core.protocols import WorldView

TERMINAL_SPEED_FACTOR = 1.2
"""``terminal`` counts speeding above this multiple of the speed limit [-]."""
SIDE_RANGE = 30.0
"""Longitudinal range of ``overtaken_right`` [m]."""
FASTER_MARGIN = 1.0
"""Speed difference above which a car on the right overtakes the ego [m/s]."""
CHECKPOINTS = 10
"""CarIntersect: the trip is cut into this many equal parts; each inner boundary is a checkpoint."""
CARLA_LOW = 0.5
"""CARLA's 25 km/h as a fraction of the speed limit (25 / 50)."""
CARLA_HIGH = 0.9
"""CARLA's 50 km/h as a fraction of the speed limit (reachable without speeding)."""
IN_LANE_HEADING = math.pi / 4
"""A car more than this off its lane's heading is not "in lane" [rad]."""

RSS_TERMS = ("rss_violation", "right_lane_available", "overtaken_right", "overtaking")


@dataclass
class Before:
    """Learned-slot quantities before a step, ``[W, L]``."""

    s: torch.Tensor
    alive: torch.Tensor
    heading: torch.Tensor
    rel_right: torch.Tensor | None
    """``[W, L, K]`` arc length of each right-lane neighbour relative to the ego (``nan``: not one)."""
    nb_idx: torch.Tensor | None
    must_yield: torch.Tensor | None = None
    """``[W, L]`` the right-of-way logic held the car at its stop line for this step."""


def snapshot(world: WorldView, need_rss: bool) -> Before:
    st, n_l = world.state, world.num_learned
    rel, idx = None, None
    if need_rss and world.scenario.lane_neighbors is not None:
        nb = rss.learned_neighbors(st, n_l)
        rel, idx = _right_lane_rel(world, nb), nb.idx
    return Before(
        st.s[:, :n_l].clone(),
        st.alive[:, :n_l].clone(),
        st.heading[:, :n_l].clone(),
        rel,
        idx,
        world.must_yield[:, :n_l].clone(),
    )


def _right_lane_rel(world: WorldView, nb: Neighbors) -> torch.Tensor:
    st, n_l = world.state, world.num_learned
    right = world.scenario.lane_neighbors[st.route[:, :n_l], 1]
    on_right = nb.valid & (nb.gather(st.route) == right.unsqueeze(2)) & (right >= 0).unsqueeze(2)
    ds = nb.gather(st.s) - st.s[:, :n_l].unsqueeze(2)
    return torch.where(on_right, ds, float("nan"))


def extra_terms(
    world: WorldView, before: Before, names: tuple[str, ...], changed: torch.Tensor
) -> dict[str, torch.Tensor]:
    """The terms ``names`` (a subset of :data:`mazone.core.rewards.presets.EXTRA_TERMS`) for this step."""
    if not names:
        return {}
    st, routes, n_l, dt = world.state, world.routes, world.num_learned, world.dt
    sl = slice(0, n_l)
    alive = before.alive
    v, a, s = st.speed[:, sl], st.accel[:, sl], st.s[:, sl]
    route = st.route[:, sl]
    pidx = routes.point_index(s)
    v_lim = routes.gather(routes.speed_limit, route, pidx).clamp(min=0.1)
    ratio = v.clamp(min=0.0) / v_lim
    half_w = 0.5 * routes.gather(routes.width, route, pidx)
    in_lane = (st.lateral[:, sl].abs() < half_w) & (st.heading_err[:, sl].abs() < IN_LANE_HEADING)
    progress = s - before.s
    out: dict[str, torch.Tensor] = {}
    need = set(names)

    def put(name: str, value: torch.Tensor) -> None:
        if name in need:
            out[name] = torch.where(alive, value.float(), 0.0)

    put("alive", torch.ones_like(v))
    if "checkpoint" in need:
        trip = (st.goal_s[:, sl] - st.start_s[:, sl]).clamp(min=1.0)
        k_before = ((before.s - st.start_s[:, sl]) / trip * CHECKPOINTS).floor().clamp(0, CHECKPOINTS - 1)
        k_after = ((s - st.start_s[:, sl]) / trip * CHECKPOINTS).floor().clamp(0, CHECKPOINTS - 1)
        put("checkpoint", (k_after - k_before).clamp(min=0))
    put("speed_ex", ratio)
    put("speed_ex_cube", ratio**3)
    put("acc_sq", a * a)
    put("neg_acc_sq", a.clamp(max=0.0) ** 2)
    put("jerk_abs", ((a - st.prev_accel[:, sl]) / dt).abs())
    if "terminal" in need:
        crashed = world.hit[:, sl] | (st.lateral[:, sl].abs() > world.scenario.off_road_lateral)
        put("terminal", crashed | (v > TERMINAL_SPEED_FACTOR * v_lim))
    put("maneuver_change", changed)
    if "yield_violation" in need and before.must_yield is not None:
        # Held before the step, and after it too close / too fast to stop before the line: the
        # hold was dropped because the car ran it (a car whose conflict cleared is still able to stop).
        stop = routes.stop_s[route]
        front = s + st.length[:, sl] / 2
        p = world.params
        can_stop = (stop - p.stop_margin - front) > v.clamp(min=0.0) ** 2 / (2 * 6.0) - 0.5
        put("yield_violation", before.must_yield & ~world.must_yield[:, sl] & ~can_stop)
    put("speed_low_in_lane", in_lane & (ratio >= CARLA_LOW) & (ratio < CARLA_HIGH))
    put("speed_high_in_lane", in_lane & (ratio >= CARLA_HIGH))
    put("speed_high", ratio >= CARLA_HIGH)
    step_ratio = progress / (v_lim * dt)
    put("closer_small", (step_ratio >= CARLA_LOW) & (step_ratio < CARLA_HIGH))
    put("closer_large", step_ratio >= CARLA_HIGH)
    if need & set(RSS_TERMS):
        out.update(_rss_terms(world, before, need, alive, ratio))
    return out


def _rss_terms(
    world: WorldView, before: Before, need: set[str], alive: torch.Tensor, ratio: torch.Tensor
) -> dict[str, torch.Tensor]:
    st, routes, n_l = world.state, world.routes, world.num_learned
    p = rss.RSSParams()
    nb = rss.learned_neighbors(st, n_l)
    v = st.speed[:, :n_l]
    out: dict[str, torch.Tensor] = {}
    zero = torch.zeros_like(v)
    if "rss_violation" in need:
        gaps = rss.lane_gaps(st, routes, st.route[:, :n_l], nb, n_l)
        close = (gaps.gap_front < rss.INF / 2) & (gaps.gap_front < rss.safe_longitudinal_distance(v, gaps.v_front, p))
        out["rss_violation"] = torch.where(alive, close.float(), zero)
    lane_nb = world.scenario.lane_neighbors
    if "right_lane_available" in need:
        _, safe_r = rss.side_safety(st, routes, lane_nb, nb, n_l, p)
        out["right_lane_available"] = torch.where(alive, safe_r.float(), zero)
    if lane_nb is None:
        for k in ("overtaken_right", "overtaking"):
            if k in need:
                out[k] = zero.clone()
        return out
    rel = _right_lane_rel(world, nb)
    if "overtaken_right" in need:
        v_j = nb.gather(st.speed)
        fast = (rel.abs() < rss.INF) & (rel.abs() <= SIDE_RANGE) & (v_j > v.unsqueeze(2) + FASTER_MARGIN)
        out["overtaken_right"] = torch.where(alive, fast.any(-1).float(), zero)
    if "overtaking" in need:
        passed = torch.zeros_like(v)
        if before.rel_right is not None and before.nb_idx is not None:
            # The same car (slot) ahead before the step and behind after it, on the right lane both times.
            same = before.nb_idx.unsqueeze(3) == nb.idx.unsqueeze(2)  # [W, L, K_before, K_after]
            after = torch.where(same, rel.unsqueeze(2), float("nan")).nan_to_num(nan=float("inf")).amin(-1)
            was_ahead = before.rel_right > 0
            now_behind = torch.isfinite(after) & (after <= 0)
            passed = (was_ahead & now_behind).sum(-1).float()
        out["overtaking"] = torch.where(alive, passed, zero)
    return out


__all__ = ["Before", "CHECKPOINTS", "extra_terms", "snapshot"]
