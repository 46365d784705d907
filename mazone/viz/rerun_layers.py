"""The static road and the attribution overlays of a Rerun recording, as layers of the top-down
view (entity paths in :mod:`mazone.viz.rerun_logger`)."""

from __future__ import annotations

import numpy as np
import rerun as rr

from mazone.viz.frame import RoadDrawing
from mazone.viz.overlays import (
    ATTENTION_RADIUS_M,
    LINK_RADIUS_M,
    SCANLINE_SPACING_M,
    SHARE_FULL_SCALE,
    polygon_scanlines,
    share_colors,
    tint_colors,
)
from mazone.viz.render import MARKING_RGB, ROAD_RGB, dash_segments

Z_SURFACE = 0.0
"""Draw order of the lane surfaces (larger is drawn on top)."""
Z_AREA = 0.5
"""Draw order of the junction area."""
Z_CENTER = 0.8
"""Draw order of the lane centre lines."""
Z_MARKING = 1.0
"""Draw order of the lane markings."""
Z_ROUTE = 2.0
"""Draw order of the learned cars' routes."""
Z_TRAIL = 3.0
"""Draw order of the vehicle trails."""
Z_ATTENDED = 4.0
"""Draw order of the attention discs on attended cars."""
Z_LINK = 5.0
"""Draw order of the ego -> neighbour attribution links."""
Z_VEHICLE = 6.0
"""Draw order of the vehicle bodies and heading arrows."""
Z_EVENT = 7.0
"""Draw order of the event markers."""


def log_road(rec: rr.RecordingStream, drawing: RoadDrawing) -> None:
    """Log ``drawing`` (already validated) as the static entities under ``world/road``."""
    rec.log(
        "world/road/surface",
        rr.LineStrips2D(
            list(drawing.centers),
            radii=drawing.lane_widths / 2,
            colors=ROAD_RGB,
            draw_order=Z_SURFACE,
        ),
        static=True,
    )
    if drawing.intersection_area is not None:
        rows = polygon_scanlines(drawing.intersection_area, SCANLINE_SPACING_M)
        outline = np.concatenate([drawing.intersection_area, drawing.intersection_area[:1]])
        rec.log(
            "world/road/intersection",
            rr.LineStrips2D(
                [*rows, outline],
                radii=SCANLINE_SPACING_M * 0.6,
                colors=ROAD_RGB,
                draw_order=Z_AREA,
            ),
            static=True,
        )
    rec.log(
        "world/road/centers",
        rr.LineStrips2D(
            list(drawing.centers),
            radii=-0.5,  # negative: UI points, a hairline at any zoom
            colors=(120, 120, 120),
            draw_order=Z_CENTER,
        ),
        static=True,
    )
    edges = zip(
        drawing.left_boundaries + drawing.right_boundaries,
        drawing.left_line_types + drawing.right_line_types,
        strict=True,
    )
    solid: list[np.ndarray] = []
    dashes: list[np.ndarray] = []
    for boundary, kind in edges:
        if kind == "continuous":
            solid.append(boundary)
        elif kind == "striped":
            dashes.append(dash_segments(boundary))
    marking = {"radii": 0.15, "colors": MARKING_RGB, "draw_order": Z_MARKING}
    rec.log("world/road/markings/continuous", rr.LineStrips2D(solid, **marking), static=True)
    dash_strips = np.concatenate(dashes) if dashes else np.zeros((0, 2, 2))
    rec.log("world/road/markings/striped", rr.LineStrips2D(dash_strips, **marking), static=True)


def log_attention(rec: rr.RecordingStream, base: str, ego: np.ndarray, nb: np.ndarray, shares: np.ndarray) -> None:
    """Log the links ego -> neighbour and the tint discs on the attended cars under ``base``.

    Args:
        rec: the recording stream.
        base: the entity path of the agent's overlay (``world/attribution/<agent>``).
        ego: ``[2]`` ego position [m].
        nb: ``[K, 2]`` neighbour positions [m] (rows of empty slots NaN).
        shares: ``[K]`` share of the attribution carried by each neighbour (NaN: empty slot).
    """
    ok = np.all(np.isfinite(nb), axis=1) & np.isfinite(shares)
    nb, shares = nb[ok], np.clip(shares[ok], 0.0, 1.0)
    strength = np.minimum(shares / SHARE_FULL_SCALE, 1.0)
    rec.log(
        f"{base}/links",
        rr.LineStrips2D(
            np.stack([np.broadcast_to(ego, nb.shape), nb], axis=1),
            radii=LINK_RADIUS_M[0] + (LINK_RADIUS_M[1] - LINK_RADIUS_M[0]) * strength,
            colors=share_colors(shares),
            labels=[f"{100 * s:.0f}%" for s in shares],
            show_labels=False,
            draw_order=Z_LINK,
        ),
    )
    rec.log(
        f"{base}/attended",
        rr.Points2D(
            nb,
            radii=ATTENTION_RADIUS_M,
            colors=tint_colors(shares),
            draw_order=Z_ATTENDED,
        ),
    )
