"""Styles and geometry of the Rerun overlays: event markers, trails, attribution links and tints.

Pure numpy helpers used by :class:`mazone.viz.rerun_logger.RerunLogger`; every length in metres.
"""

from __future__ import annotations

import numpy as np

from mazone.viz.render import ROAD_RGB

EVENT_RGB: dict[str, tuple[int, int, int]] = {
    "collision": (255, 40, 40),
    "off_road": (255, 150, 0),
    "arrived": (40, 220, 120),
    "timeout": (180, 180, 180),
}
"""Marker colour per event kind; other kinds are drawn white."""
EVENT_MARKER_RADIUS_M = 1.5
"""Radius of an event marker [m]."""
SCANLINE_SPACING_M = 0.5
"""Row spacing [m] of the horizontal strips that fill the intersection area."""
ATTENTION_RADIUS_M = 3.0
"""Radius [m] of the tint disc drawn on an attended car."""
TRAIL_LEARNED_RGBA = (150, 230, 120, 160)
"""Trail colour of learned cars."""
TRAIL_SCRIPTED_RGBA = (170, 210, 255, 140)
"""Trail colour of scripted cars."""
SHARE_FULL_SCALE = 0.5
"""Attribution share drawn at full strength (red, widest, most opaque): a neighbour carrying half
of a decision's total absolute attribution dominates it."""
LINK_RADIUS_M = (0.1, 1.0)
"""Radius [m] of an attribution link at share 0 and at ``SHARE_FULL_SCALE``."""
ATTENDED_MIX = (0.25, 1.0)
"""How much of the share colour the tint disc mixes into the road colour, at share 0 and at
``SHARE_FULL_SCALE`` (the discs are opaque: the viewer darkens translucent points)."""


def share_colors(shares: np.ndarray, alpha: np.ndarray | float = 255) -> np.ndarray:
    """Colours ``uint8 [K, 4]`` for attribution shares: yellow (0) to red (``SHARE_FULL_SCALE``
    and above).
    """
    s = np.clip(np.nan_to_num(shares, nan=0.0) / SHARE_FULL_SCALE, 0.0, 1.0)
    rgba = np.empty((s.shape[0], 4), dtype=np.uint8)
    rgba[:, 0] = 255
    rgba[:, 1] = np.round(230 * (1.0 - s)).astype(np.uint8)
    rgba[:, 2] = 0
    rgba[:, 3] = np.broadcast_to(np.asarray(alpha), s.shape).astype(np.uint8)
    return rgba


def tint_colors(shares: np.ndarray) -> np.ndarray:
    """Opaque tint ``uint8 [K, 3]``: the road colour mixed with :func:`share_colors` by share."""
    strength = np.clip(np.nan_to_num(shares, nan=0.0) / SHARE_FULL_SCALE, 0.0, 1.0)[:, None]
    mix = ATTENDED_MIX[0] + (ATTENDED_MIX[1] - ATTENDED_MIX[0]) * strength
    target = share_colors(shares)[:, :3].astype(np.float64)
    road = np.asarray(ROAD_RGB, dtype=np.float64)[None, :]
    return np.round(road + mix * (target - road)).astype(np.uint8)


def polygon_scanlines(polygon: np.ndarray, spacing: float) -> np.ndarray:
    """Horizontal segments ``[S, 2, 2]`` [m] filling ``polygon`` ``[Q, 2]`` (even-odd rule).

    Rows are ``spacing`` [m] apart, centred in the polygon's y-extent.
    """
    if not spacing > 0:
        raise ValueError(f"spacing must be > 0 [m], got {spacing}")
    a = polygon
    b = np.roll(polygon, -1, axis=0)
    y_lo, y_hi = a[:, 1].min(), a[:, 1].max()
    n_rows = max(1, int(np.floor((y_hi - y_lo) / spacing)))
    ys = y_lo + (np.arange(n_rows) + 0.5) * (y_hi - y_lo) / n_rows  # [R]
    y0, y1 = a[None, :, 1], b[None, :, 1]
    crosses = (ys[:, None] >= np.minimum(y0, y1)) & (ys[:, None] < np.maximum(y0, y1))  # [R, Q]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ys[:, None] - y0) / (y1 - y0)
    xs = np.where(crosses, a[None, :, 0] + t * (b[None, :, 0] - a[None, :, 0]), np.inf)
    xs.sort(axis=1)
    counts = crosses.sum(axis=1)  # even for a closed polygon
    pairs = np.arange(0, xs.shape[1] - 1, 2)
    valid = pairs[None, :] + 1 < counts[:, None]  # [R, Q//2]
    r_idx, p_idx = np.nonzero(valid)
    x_start = xs[r_idx, pairs[p_idx]]
    x_end = xs[r_idx, pairs[p_idx] + 1]
    y = ys[r_idx]
    return np.stack([np.stack([x_start, y], -1), np.stack([x_end, y], -1)], axis=1)


def vehicle_trails(
    hist_ids: np.ndarray, hist_xy: np.ndarray, current_ids: np.ndarray, max_jump: float
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Trail polylines of the vehicles in ``current_ids`` from a position history.

    Args:
        hist_ids: ``int64 [H]`` vehicle id of each history row, rows in time order.
        hist_xy: ``[H, 2]`` positions [m].
        current_ids: ids of the vehicles to draw trails for.
        max_jump: a step longer than this [m] starts a new trail (a respawned car that got its
            id back, a new episode); only each vehicle's latest trail is kept.

    Returns:
        ``(ids [T], strips)``: the vehicles with at least two trail points and their trails
        ``[P_t, 2]``, oldest point first.

    """
    order = np.argsort(hist_ids, kind="stable")  # stable: keeps time order per id
    ids, xy = hist_ids[order], hist_xy[order]
    if ids.size == 0:
        return ids, []
    new_id = np.ones(ids.shape[0], dtype=bool)
    new_id[1:] = ids[1:] != ids[:-1]
    jump = np.zeros(ids.shape[0], dtype=bool)
    jump[1:] = np.linalg.norm(np.diff(xy, axis=0), axis=1) > max_jump
    segment = np.cumsum(new_id | jump) - 1  # [H] segment index per row
    id_starts = np.flatnonzero(new_id)
    last_segment = np.maximum.reduceat(segment, id_starts)  # latest segment of each id
    row_group = np.cumsum(new_id) - 1
    keep = (segment == last_segment[row_group]) & np.isin(ids, current_ids)
    ids, xy = ids[keep], xy[keep]
    if ids.size == 0:
        return ids, []
    cut = np.flatnonzero(np.diff(ids)) + 1
    starts = np.concatenate([[0], cut])
    long_enough = np.diff(np.concatenate([starts, [ids.shape[0]]])) >= 2
    groups = np.split(xy, cut)
    return ids[starts][long_enough], [g for g, ok in zip(groups, long_enough, strict=True) if ok]
