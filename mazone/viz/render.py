"""Top-down ``rgb_array`` renderer: road surface, lane markings and cars as rotated rectangles.

Rasterised with Pillow's ``ImageDraw`` on precomputed pixel coordinates. The road layer depends
only on the drawing and the view, so it is cached per :class:`~mazone.viz.frame.RoadDrawing`
object and view; a frame then costs one copy plus one polygon per car.

The picture uses highway-env's convention: image column grows with ``x``, image row with ``y``.
"""

from __future__ import annotations

import weakref

import numpy as np
from PIL import Image, ImageDraw

from mazone.viz.frame import RoadDrawing, VehicleFrame

GRASS_RGB = (100, 100, 100)
"""Off-road background colour (highway-env's grey)."""
ROAD_RGB = (60, 60, 60)
"""Road surface colour."""
MARKING_RGB = (255, 255, 255)
"""Lane marking colour."""
LEARNED_RGB = (50, 200, 0)
"""Fill colour of learned cars (highway-env's ego green)."""
SCRIPTED_RGB = (100, 200, 255)
"""Fill colour of scripted cars (highway-env's blue)."""
OUTLINE_RGB = (20, 20, 20)
"""Car outline colour."""
ROUTE_RGB = (50, 200, 0)
"""Colour of learned cars' routes."""

STRIPE_LENGTH_M = 3.0
"""Length of one dash of a striped marking [m] (highway-env's ``STRIPE_LENGTH``)."""
STRIPE_PERIOD_M = 3.0 + 4.33
"""Dash plus gap [m] (highway-env's ``STRIPE_LENGTH + STRIPE_SPACING``)."""
MARKING_WIDTH_M = 0.3
"""Painted line width [m]."""
WINDSHIELD_FRACTION = 0.25
"""Front fraction of a car's length drawn darker so the heading is visible."""

_ViewKey = tuple[int, int, float, float, float]
_ROAD_CACHE: weakref.WeakKeyDictionary[RoadDrawing, dict[_ViewKey, np.ndarray]] = weakref.WeakKeyDictionary()
_DASH_CACHE: weakref.WeakKeyDictionary[RoadDrawing, tuple[list[np.ndarray], list[np.ndarray]]] = (
    weakref.WeakKeyDictionary()
)
_ROAD_CACHE_VIEWS = 8
"""Road rasters kept per drawing (a camera that follows a car changes the view every frame)."""


def view_transform(
    drawing: RoadDrawing,
    width: int,
    height: int,
    center: tuple[float, float] | np.ndarray | None = None,
    pixels_per_meter: float | None = None,
) -> tuple[float, float, float]:
    """Resolve the camera: ``(center_x [m], center_y [m], pixels_per_meter [px/m])``.

    ``center`` defaults to the middle of ``drawing.bounds``; ``pixels_per_meter`` defaults to the
    largest scale at which the whole drawing fits the image.
    """
    if not (isinstance(width, int | np.integer) and isinstance(height, int | np.integer)):
        raise ValueError(f"width and height must be integers [px], got {width!r}, {height!r}")
    if not (1 <= width <= 8192 and 1 <= height <= 8192):
        raise ValueError(f"width and height must be in [1, 8192] px, got {width}x{height}")
    x0, y0, x1, y1 = drawing.bounds
    if center is None:
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    else:
        c = np.asarray(center, dtype=np.float64)
        if c.shape != (2,) or not np.all(np.isfinite(c)):
            raise ValueError(f"center must be a finite (x, y) pair [m], got {center!r}")
        cx, cy = float(c[0]), float(c[1])
    if pixels_per_meter is None:
        span_x, span_y = max(x1 - x0, 1e-6), max(y1 - y0, 1e-6)
        ppm = min(width / span_x, height / span_y)
    else:
        ppm = float(pixels_per_meter)
        if not (np.isfinite(ppm) and ppm > 0):
            raise ValueError(f"pixels_per_meter must be > 0 [px/m], got {pixels_per_meter!r}")
    return float(cx), float(cy), float(ppm)


def follow_center(frame: VehicleFrame) -> tuple[float, float]:
    """A camera centre [m] that follows the learned cars: their centroid (of all cars if there is
    no learned one, ``(0, 0)`` for an empty frame). For long roads (highways) pass it as
    ``render_top_down(..., center=follow_center(frame), pixels_per_meter=5.0)``.
    """
    pick = frame.learned if frame.learned.any() else np.ones(frame.num_vehicles, dtype=bool)
    if not pick.any():
        return 0.0, 0.0
    return float(frame.x[pick].mean()), float(frame.y[pick].mean())


def world_to_pixels(xy: np.ndarray, width: int, height: int, cx: float, cy: float, ppm: float) -> np.ndarray:
    """Map world points ``[..., 2]`` [m] to pixel coordinates ``[..., 2]`` (column, row) [px]."""
    px = (xy[..., 0] - cx) * ppm + width / 2
    py = (xy[..., 1] - cy) * ppm + height / 2
    return np.stack([px, py], axis=-1)


def _visible_runs(pix: np.ndarray, width: int, height: int, margin: float) -> list[slice]:
    """Index ranges of a pixel polyline ``[P, 2]`` that come within ``margin`` px of the image.

    Each run is widened by one sample on both sides so segments crossing the border stay whole.
    """
    inside = (
        (pix[:, 0] >= -margin) & (pix[:, 0] <= width + margin) & (pix[:, 1] >= -margin) & (pix[:, 1] <= height + margin)
    )
    if inside.all():
        return [slice(0, pix.shape[0])]
    keep = inside.copy()
    keep[1:] |= inside[:-1]
    keep[:-1] |= inside[1:]
    edges = np.flatnonzero(np.diff(np.concatenate([[0], keep.astype(np.int8), [0]])))
    return [slice(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True) if b - a >= 2]


def dash_segments(polyline: np.ndarray) -> np.ndarray:
    """Dash end points ``[D, 2, 2]`` [m] of a striped marking along ``polyline`` ``[P, 2]``.

    Dashes start every :data:`STRIPE_PERIOD_M` of arc length from the polyline's first point.
    """
    seg = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    starts = np.arange(0.0, s[-1], STRIPE_PERIOD_M)
    ends = np.minimum(starts + STRIPE_LENGTH_M, s[-1])
    at = np.stack([starts, ends], axis=1)  # [D, 2]
    return np.stack([np.interp(at, s, polyline[:, 0]), np.interp(at, s, polyline[:, 1])], axis=-1)


def _lane_dashes(drawing: RoadDrawing) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Dashes of every left and right boundary (computed on whole lanes, so the pattern does not
    slide with the camera), cached per drawing.
    """
    cached = _DASH_CACHE.get(drawing)
    if cached is None:
        cached = (
            [dash_segments(b) for b in drawing.left_boundaries],
            [dash_segments(b) for b in drawing.right_boundaries],
        )
        _DASH_CACHE[drawing] = cached
    return cached


def _flat(pix: np.ndarray) -> list[float]:
    return pix.reshape(-1).tolist()


def _draw_road(drawing: RoadDrawing, width: int, height: int, cx: float, cy: float, ppm: float) -> np.ndarray:
    img = Image.new("RGB", (width, height), GRASS_RGB)
    draw = ImageDraw.Draw(img)
    margin = float(drawing.lane_widths.max(initial=0.0)) * ppm + 2.0
    if drawing.intersection_area is not None:
        draw.polygon(
            _flat(world_to_pixels(drawing.intersection_area, width, height, cx, cy, ppm)),
            fill=ROAD_RGB,
        )
    left_pix = [world_to_pixels(b, width, height, cx, cy, ppm) for b in drawing.left_boundaries]
    right_pix = [world_to_pixels(b, width, height, cx, cy, ppm) for b in drawing.right_boundaries]
    center_pix = [world_to_pixels(c, width, height, cx, cy, ppm) for c in drawing.centers]
    runs = [_visible_runs(c, width, height, margin) for c in center_pix]
    for lp, rp, lane_runs in zip(left_pix, right_pix, runs, strict=True):
        for r in lane_runs:
            draw.polygon(_flat(np.concatenate([lp[r], rp[r][::-1]])), fill=ROAD_RGB)
    line_px = max(1, round(MARKING_WIDTH_M * ppm))
    left_dashes, right_dashes = _lane_dashes(drawing)
    sides = (
        (left_pix, left_dashes, drawing.left_line_types),
        (right_pix, right_dashes, drawing.right_line_types),
    )
    for pix_list, dash_list, kinds in sides:
        for pix, dashes, kind, lane_runs in zip(pix_list, dash_list, kinds, runs, strict=True):
            if kind == "continuous":
                for r in lane_runs:
                    draw.line(_flat(pix[r]), fill=MARKING_RGB, width=line_px)
            elif kind == "striped":
                dash_pix = world_to_pixels(dashes, width, height, cx, cy, ppm)  # [D, 2, 2]
                lo, hi = dash_pix.min(axis=1), dash_pix.max(axis=1)
                seen = (hi[:, 0] >= 0) & (lo[:, 0] <= width) & (hi[:, 1] >= 0) & (lo[:, 1] <= height)
                for dash in dash_pix[seen]:
                    draw.line(_flat(dash), fill=MARKING_RGB, width=line_px)
    return np.asarray(img, dtype=np.uint8)


def _road_layer(drawing: RoadDrawing, width: int, height: int, cx: float, cy: float, ppm: float) -> np.ndarray:
    key: _ViewKey = (width, height, cx, cy, ppm)
    views = _ROAD_CACHE.setdefault(drawing, {})
    layer = views.get(key)
    if layer is None:
        layer = _draw_road(drawing, width, height, cx, cy, ppm)
        if len(views) >= _ROAD_CACHE_VIEWS:
            views.pop(next(iter(views)))
        views[key] = layer
    return layer


def render_top_down(
    drawing: RoadDrawing,
    frame: VehicleFrame,
    width: int = 600,
    height: int = 600,
    center: tuple[float, float] | np.ndarray | None = None,
    pixels_per_meter: float | None = None,
) -> np.ndarray:
    """Render one top-down picture of the road and the vehicles.

    Args:
        drawing: the static road.
        frame: the vehicles to draw; learned cars in :data:`LEARNED_RGB`, scripted ones in
            :data:`SCRIPTED_RGB`, each with a darker front band showing its heading, and the
            learned cars' routes as thin lines.
        width: image width [px], in ``[1, 8192]``.
        height: image height [px], in ``[1, 8192]``.
        center: world point [m] at the image centre; defaults to the middle of the road.
        pixels_per_meter: scale [px/m]; defaults to fitting the whole road in the image.

    Returns:
        ``uint8 [height, width, 3]`` RGB image.

    """
    cx, cy, ppm = view_transform(drawing, width, height, center, pixels_per_meter)
    img = Image.fromarray(_road_layer(drawing, width, height, cx, cy, ppm).copy())
    draw = ImageDraw.Draw(img)
    route_px = max(1, round(0.15 * ppm))
    for poly in frame.route.values():
        if poly.shape[0] >= 2:
            draw.line(
                _flat(world_to_pixels(poly, width, height, cx, cy, ppm)),
                fill=ROUTE_RGB,
                width=route_px,
            )
    if frame.num_vehicles:
        corners = frame.corners()  # [M, 4, 2]: FL, FR, RR, RL
        # windshield band: the front WINDSHIELD_FRACTION of the body
        band_back = corners[:, [0, 1]] + WINDSHIELD_FRACTION * (corners[:, [3, 2]] - corners[:, [0, 1]])
        band = np.concatenate([corners[:, [0, 1]], band_back[:, [1, 0]]], axis=1)
        body_pix = world_to_pixels(corners, width, height, cx, cy, ppm)
        band_pix = world_to_pixels(band, width, height, cx, cy, ppm)
        lo = body_pix.min(axis=1)
        hi = body_pix.max(axis=1)
        visible = (hi[:, 0] >= 0) & (lo[:, 0] < width) & (hi[:, 1] >= 0) & (lo[:, 1] < height)
        fills = np.where(frame.learned[:, None], LEARNED_RGB, SCRIPTED_RGB)
        fronts = (fills * 0.55).astype(np.int64)
        for i in np.flatnonzero(visible):
            draw.polygon(_flat(body_pix[i]), fill=tuple(fills[i].tolist()), outline=OUTLINE_RGB)
            draw.polygon(_flat(band_pix[i]), fill=tuple(fronts[i].tolist()))
    return np.asarray(img, dtype=np.uint8)
