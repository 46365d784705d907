"""Plain-array snapshots of the road and the vehicles, the input of every mazone visualiser.

Coordinates are highway-env's world frame: ``x`` [m] to the east, ``y`` [m] such that a lane
position at lateral offset ``+w/2`` lies on the lane's ``line_types[1]`` side, and ``heading``
[rad] measured from ``+x`` towards ``+y``. highway-env draws ``+y`` downwards on screen, and so do
:func:`mazone.viz.render.render_top_down` and the Rerun 2D view, so pictures match highway-env's.

The engine builds these with :func:`road_drawing_from_network` (static, once per road) and its
``vehicle_frame()`` (every step); the renderer and the Rerun logger only read them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np

if TYPE_CHECKING:
    from highway_env.road.road import RoadNetwork

LineKind = Literal["none", "striped", "continuous"]
LINE_KINDS: tuple[LineKind, ...] = ("none", "striped", "continuous")

# highway-env's LineType codes: NONE = 0, STRIPED = 1, CONTINUOUS = 2, CONTINUOUS_LINE = 3.
_HIGHWAY_ENV_LINE_KIND: dict[int, LineKind] = {
    0: "none",
    1: "striped",
    2: "continuous",
    3: "continuous",
}


@dataclass(frozen=True, eq=False)
class RoadDrawing:
    """The static road, sampled into polylines. One entry per lane in every tuple.

    Attributes:
        lane_ids: ``(from_node, to_node, index)`` of each lane in the highway-env network.
        centers: lane center polylines, each ``float64 [P_l, 2]`` [m], ordered along the lane.
        left_boundaries: the lane edge at lateral ``-width/2`` (highway-env's ``line_types[0]``
            side), ``float64 [P_l, 2]`` [m], sample for sample with ``centers``.
        right_boundaries: the lane edge at lateral ``+width/2`` (``line_types[1]`` side),
            ``float64 [P_l, 2]`` [m].
        left_line_types, right_line_types: marking drawn on each edge, one of
            ``"none" | "striped" | "continuous"``.
        lane_widths: ``float64 [L]`` mean lane width [m].
        intersection_area: optional ``float64 [Q, 2]`` [m] polygon (not closed: the last vertex
            connects back to the first) of the junction surface not covered by lanes.
        bounds: ``(x_min, y_min, x_max, y_max)`` [m] of everything drawn.

    Identity semantics (``eq=False``): renderers cache the rasterised road per drawing object.

    """

    lane_ids: tuple[tuple[str, str, int], ...]
    centers: tuple[np.ndarray, ...]
    left_boundaries: tuple[np.ndarray, ...]
    right_boundaries: tuple[np.ndarray, ...]
    left_line_types: tuple[LineKind, ...]
    right_line_types: tuple[LineKind, ...]
    lane_widths: np.ndarray
    intersection_area: np.ndarray | None
    bounds: tuple[float, float, float, float]

    @property
    def num_lanes(self) -> int:
        return len(self.centers)

    def validate(self) -> None:
        """Raise ``ValueError`` if the per-lane tuples disagree in length or shape."""
        n = self.num_lanes
        for name in (
            "lane_ids",
            "left_boundaries",
            "right_boundaries",
            "left_line_types",
            "right_line_types",
        ):
            if len(getattr(self, name)) != n:
                raise ValueError(
                    f"RoadDrawing.{name} has {len(getattr(self, name))} entries, expected one per lane ({n})"
                )
        if self.lane_widths.shape != (n,):
            raise ValueError(f"RoadDrawing.lane_widths has shape {self.lane_widths.shape}, expected ({n},)")
        for i, (c, lb, rb) in enumerate(zip(self.centers, self.left_boundaries, self.right_boundaries, strict=True)):
            if c.ndim != 2 or c.shape[1] != 2 or c.shape[0] < 2:
                raise ValueError(f"RoadDrawing.centers[{i}] has shape {c.shape}, expected [P>=2, 2]")
            if lb.shape != c.shape or rb.shape != c.shape:
                raise ValueError(
                    f"RoadDrawing boundaries of lane {i} have shapes {lb.shape}, "
                    f"{rb.shape}, expected {c.shape} like its center"
                )
        for kind in self.left_line_types + self.right_line_types:
            if kind not in LINE_KINDS:
                raise ValueError(f"RoadDrawing line type {kind!r} is not one of {LINE_KINDS}")
        if self.intersection_area is not None and (
            self.intersection_area.ndim != 2
            or self.intersection_area.shape[1] != 2
            or self.intersection_area.shape[0] < 3
        ):
            raise ValueError(
                f"RoadDrawing.intersection_area has shape {self.intersection_area.shape}, expected [Q>=3, 2]"
            )
        x0, y0, x1, y1 = self.bounds
        if not (x1 >= x0 and y1 >= y0):
            raise ValueError(f"RoadDrawing.bounds {self.bounds} must be (x_min, y_min, x_max, y_max)")


def road_drawing_from_network(
    network: RoadNetwork,
    ds: float = 1.0,
    intersection_area: np.ndarray | None = None,
) -> RoadDrawing:
    """Sample every lane of a highway-env ``RoadNetwork`` into a :class:`RoadDrawing`.

    Args:
        network: the highway-env road network (``network.graph[from][to] -> [lane, ...]``).
        ds: sampling step along each lane [m], ``> 0``; each lane gets at least 2 samples and its
            end point exactly.
        intersection_area: optional ``[Q, 2]`` polygon [m] of the junction surface.

    Returns:
        The drawing; lanes in the network's insertion order.

    """
    if not ds > 0:
        raise ValueError(f"ds must be > 0 [m], got {ds}")
    lane_ids: list[tuple[str, str, int]] = []
    centers: list[np.ndarray] = []
    lefts: list[np.ndarray] = []
    rights: list[np.ndarray] = []
    left_types: list[LineKind] = []
    right_types: list[LineKind] = []
    widths: list[float] = []
    for from_node, to_dict in network.graph.items():
        for to_node, lanes in to_dict.items():
            for index, lane in enumerate(lanes):
                n = max(2, int(np.ceil(lane.length / ds)) + 1)
                s = np.linspace(0.0, lane.length, n)
                w = np.array([lane.width_at(si) for si in s], dtype=np.float64)
                # highway-env lanes are scalar functions of (s, lateral); sampling is static setup.
                centers.append(np.array([lane.position(si, 0.0) for si in s], dtype=np.float64))
                lefts.append(
                    np.array(
                        [lane.position(si, -wi / 2) for si, wi in zip(s, w, strict=True)],
                        dtype=np.float64,
                    )
                )
                rights.append(
                    np.array(
                        [lane.position(si, wi / 2) for si, wi in zip(s, w, strict=True)],
                        dtype=np.float64,
                    )
                )
                kinds = [_HIGHWAY_ENV_LINE_KIND.get(int(t), "continuous") for t in lane.line_types]
                left_types.append(kinds[0])
                right_types.append(kinds[1])
                widths.append(float(w.mean()))
                lane_ids.append((str(from_node), str(to_node), index))
    if not centers:
        raise ValueError("network has no lanes to draw")
    area = None
    if intersection_area is not None:
        area = np.asarray(intersection_area, dtype=np.float64)
    points = np.concatenate(lefts + rights + ([area] if area is not None else []))
    lo, hi = points.min(axis=0), points.max(axis=0)
    drawing = RoadDrawing(
        lane_ids=tuple(lane_ids),
        centers=tuple(centers),
        left_boundaries=tuple(lefts),
        right_boundaries=tuple(rights),
        left_line_types=tuple(left_types),
        right_line_types=tuple(right_types),
        lane_widths=np.asarray(widths, dtype=np.float64),
        intersection_area=area,
        bounds=(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])),
    )
    drawing.validate()
    return drawing


@dataclass(frozen=True, eq=False)
class VehicleFrame:
    """The vehicles of one world at one instant; every array has shape ``[M]`` (M vehicles).

    Attributes:
        id: ``int64 [M]`` vehicle ids, unique within the frame and stable over a vehicle's life.
        x, y: ``float [M]`` centre position [m].
        heading: ``float [M]`` yaw [rad], from ``+x`` towards ``+y``.
        speed: ``float [M]`` [m/s].
        length, width: ``float [M]`` body size [m] (length along the heading).
        learned: ``bool [M]``: ``True`` for cars driven by the learned policy.
        route: vehicle id -> ``float [P, 2]`` polyline [m] of the planned path, for learned cars
            that have one (may be empty).

    """

    id: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    length: np.ndarray
    width: np.ndarray
    learned: np.ndarray
    route: dict[int, np.ndarray] = field(default_factory=dict)

    @property
    def num_vehicles(self) -> int:
        return int(self.id.shape[0])

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first field with a bad shape, dtype or value."""
        m = self.id.shape
        if self.id.ndim != 1 or self.id.dtype != np.int64:
            raise ValueError(f"VehicleFrame.id must be int64 [M], got {self.id.dtype} {m}")
        if np.unique(self.id).shape != m:
            raise ValueError("VehicleFrame.id values must be unique")
        for name in ("x", "y", "heading", "speed", "length", "width"):
            a = getattr(self, name)
            if a.shape != m or not np.issubdtype(a.dtype, np.floating):
                raise ValueError(f"VehicleFrame.{name} must be float {m}, got {a.dtype} {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"VehicleFrame.{name} must be finite")
        if np.any(self.length <= 0) or np.any(self.width <= 0):
            raise ValueError("VehicleFrame.length and .width must be > 0 [m]")
        if self.learned.shape != m or self.learned.dtype != np.bool_:
            raise ValueError(f"VehicleFrame.learned must be bool {m}, got {self.learned.dtype} {self.learned.shape}")
        for vid, poly in self.route.items():
            if poly.ndim != 2 or poly.shape[1] != 2:
                raise ValueError(f"VehicleFrame.route[{vid}] has shape {poly.shape}, expected [P, 2]")

    def corners(self) -> np.ndarray:
        """Body corners ``float64 [M, 4, 2]`` [m]: front-left, front-right, rear-right, rear-left.

        "Left" is lateral ``-width/2`` (the ``line_types[0]`` side of a lane the car follows).
        """
        c, s = np.cos(self.heading), np.sin(self.heading)
        fwd = np.stack([c, s], axis=-1)  # [M, 2]
        lat = np.stack([-s, c], axis=-1)  # [M, 2], +lateral
        sign_long = np.array([1.0, 1.0, -1.0, -1.0])
        sign_lat = np.array([-1.0, 1.0, 1.0, -1.0])
        half_l = (self.length / 2)[:, None, None]
        half_w = (self.width / 2)[:, None, None]
        center = np.stack([self.x, self.y], axis=-1)[:, None, :]
        return (
            center
            + sign_long[None, :, None] * half_l * fwd[:, None, :]
            + sign_lat[None, :, None] * half_w * lat[:, None, :]
        ).astype(np.float64)


def empty_vehicle_frame() -> VehicleFrame:
    """A frame with no vehicles (M = 0)."""
    f = np.zeros(0, dtype=np.float64)
    return VehicleFrame(
        id=np.zeros(0, dtype=np.int64),
        x=f,
        y=f,
        heading=f,
        speed=f,
        length=f,
        width=f,
        learned=np.zeros(0, dtype=bool),
    )


@dataclass(frozen=True)
class VehicleEvent:
    """Something that happened to one vehicle at one step.

    Attributes:
        kind: event name, e.g. ``"collision"``, ``"off_road"``, ``"arrived"``, ``"timeout"``.
        vehicle_id: id of the vehicle (as in :class:`~mazone.viz.frame.VehicleFrame.id`).
        x: where it happened [m].
        y: where it happened [m].
        agent: agent name for learned cars, ``None`` for scripted ones.

    """

    kind: str
    vehicle_id: int
    x: float
    y: float
    agent: str | None = None
