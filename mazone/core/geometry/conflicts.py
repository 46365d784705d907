"""Conflict zones between routes: where two routes' centrelines come close on lanes they do not
share, and which of the two cars has right of way there."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from mazone.core.geometry.road import RouteSet

CONFLICT_CLEARANCE = 3.2
"""Distance between two routes' centrelines [m] below which they conflict."""


@dataclass
class ConflictTable:
    """Static conflict zones between every pair of routes, ``[R, R]`` tensors.

    For routes ``a`` (row) and ``b`` (column) whose centrelines come closer than ``clearance`` on
    lanes they do not share, ``s_in[a, b]`` / ``s_out[a, b]`` bound the stretch of route ``a`` [m]
    inside the zone (``s_in[b, a]`` / ``s_out[b, a]`` for route ``b``). ``b_has_priority[a, b]`` is
    True when a car on ``b`` has right of way over a car on ``a``; ``tie[a, b]`` marks pairs that
    the rule cannot order (resolved at run time by waiting time).
    """

    exists: torch.Tensor
    s_in: torch.Tensor
    s_out: torch.Tensor
    b_has_priority: torch.Tensor
    tie: torch.Tensor


def build_conflicts(
    routes: RouteSet,
    right_of_way: str,
    clearance: float = CONFLICT_CLEARANCE,
) -> ConflictTable:
    """Find conflict zones between routes and order them by a right-of-way rule.

    Args:
        routes: compiled routes.
        right_of_way: ``"priority_road"`` (highway-env lane priorities; ties by the right-hand rule)
            or ``"right_hand"`` (the car approaching from the right has priority, as in the
            CarIntersect paper; a left turn yields to oncoming traffic).
        clearance: distance between centrelines [m] below which two routes conflict.
    """
    if right_of_way not in ("priority_road", "right_hand"):
        raise ValueError(f"right_of_way must be 'priority_road' or 'right_hand' (got {right_of_way!r})")
    pts = routes.points.cpu().numpy()
    lane = routes.lane_id.cpu().numpy()
    head = routes.heading.cpu().numpy()
    prio = routes.priority.cpu().numpy()
    kind = routes.kind.cpu().numpy()
    ds = routes.ds
    r_n = routes.num_routes
    exists = np.zeros((r_n, r_n), dtype=bool)
    s_in = np.full((r_n, r_n), np.inf)
    s_out = np.full((r_n, r_n), -np.inf)
    b_prio = np.zeros((r_n, r_n), dtype=bool)
    tie = np.zeros((r_n, r_n), dtype=bool)
    stop = routes.stop_s.cpu().numpy()
    for a in range(r_n):
        na = int(routes.length[a].item() / ds)
        for b in range(r_n):
            if a == b:
                continue
            if lane[a, 0] == lane[b, 0]:
                continue  # same entry: ordered by car following until the routes diverge
            nb = int(routes.length[b].item() / ds)
            pa, pb = pts[a, :na], pts[b, :nb]
            la, lb = lane[a, :na], lane[b, :nb]
            d = np.linalg.norm(pa[:, None] - pb[None], axis=-1)
            shared = la[:, None] == lb[None]
            close = (d < clearance) & ~shared
            if not close.any():
                continue
            rows = np.nonzero(close.any(1))[0]
            exists[a, b] = True
            s_in[a, b] = rows.min() * ds
            s_out[a, b] = rows.max() * ds
            # Right of way, from the approach headings at the stop lines.
            ia = min(int(min(stop[a], routes.length[a].item()) / ds), na - 1)
            ib = min(int(min(stop[b], routes.length[b].item()) / ds), nb - 1)
            ha, hb = head[a, ia], head[b, ib]
            rel = float(np.angle(np.exp(1j * (hb - ha))))
            from_right = abs(float(np.angle(np.exp(1j * (rel + math.pi / 2))))) < math.pi / 4
            from_left = abs(float(np.angle(np.exp(1j * (rel - math.pi / 2))))) < math.pi / 4
            opposite = abs(rel) > 3 * math.pi / 4
            if from_right:
                rh = 1
            elif from_left:
                rh = -1
            elif opposite:
                # A left turn (or U-turn) yields to oncoming traffic that does not turn left.
                a_turns = kind[a] in (2, 3)
                b_turns = kind[b] in (2, 3)
                rh = 1 if (a_turns and not b_turns) else (-1 if (b_turns and not a_turns) else 0)
            else:
                rh = 0
            if right_of_way == "priority_road":
                cols = np.nonzero(close.any(0))[0]
                za = prio[a, int(rows.min())]
                zb = prio[b, int(cols.min())]
                if zb > za:
                    b_prio[a, b] = True
                elif zb == za:
                    b_prio[a, b] = rh > 0
                    tie[a, b] = rh == 0
            else:
                b_prio[a, b] = rh > 0
                tie[a, b] = rh == 0

    def t(x: np.ndarray, dtype: torch.dtype) -> torch.Tensor:
        return torch.as_tensor(x, dtype=dtype, device=routes.points.device)

    return ConflictTable(
        exists=t(exists, torch.bool),
        s_in=t(np.where(exists, s_in, 0.0), torch.float32),
        s_out=t(np.where(exists, s_out, 0.0), torch.float32),
        b_has_priority=t(b_prio, torch.bool),
        tie=t(tie, torch.bool),
    )
