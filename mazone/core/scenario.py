"""What a scenario hands the engine: a road network, compiled routes, spawn cells and its rules.

The core never imports a scenario: :mod:`mazone.scenarios` builds a :class:`ScenarioDef`, the
front-ends pass it to :class:`mazone.core.world.World`, and the world applies the rules the
scenario declares (:class:`ScenarioRule`) to its scripted commands.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np
import torch
from highway_env.road.road import RoadNetwork

from mazone.core.geometry.conflicts import ConflictTable
from mazone.core.geometry.road import RouteSet

if TYPE_CHECKING:
    from mazone.core.control.idm import IDMParams
    from mazone.core.state import VehicleState


@runtime_checkable
class ScenarioRule(Protocol):
    """A traffic rule of one scenario that the generic controllers do not know (the roundabout's
    entry gap acceptance). The world applies it whenever it has computed its scripted commands for
    the next step: at the end of its construction, of ``World.reset`` and of ``World.step``."""

    def to(self, device: torch.device | str) -> ScenarioRule:
        """The rule with its tables on ``device``."""
        ...

    def apply(
        self, state: VehicleState, routes: RouteSet, params: IDMParams, accel: torch.Tensor, dt: float
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(accel, hold)``: the scripted accelerations ``accel`` ``[W, V]`` [m/s^2] of the next
        step of ``dt`` [s] as the rule limits them, and the cars ``[W, V]`` it holds at their stop
        line (added to the world's ``must_yield``)."""
        ...


@dataclass
class ScenarioDef:
    """A compiled scenario.

    Attributes:
        name: scenario name.
        network: the highway-env road network the routes are sampled from.
        routes: compiled routes (every route any car may drive).
        conflicts: conflict zones between routes (``None``: no crossing traffic).
        lane_neighbors: ``[R, 2]`` route of the lane left / right of each route (-1: none), for
            lane changes (``None``: routes are fixed).
        entry_routes: ``[E, K]`` routes scripted cars entering at entry ``e`` may take (-1 pad).
        learned_routes: ``[E, K]`` routes learned cars entering at entry ``e`` may take (-1 pad).
        learned_cells: ``[C, 3]`` spawn cells for learned cars: ``(entry, s_min, s_max)`` [m]; two
            cars placed in different cells at once never overlap.
        trip_length: if set, a learned car arrives after driving this far [m] instead of at the
            route's ``arrive_s``.
        off_road_lateral: lateral offset from the route beyond which a car is off the road [m].
        speed_scale: speed normalising the observation [m/s].
        extent: ``(xmin, xmax, ymin, ymax)`` of the road [m].
    """

    name: str
    network: RoadNetwork
    routes: RouteSet
    conflicts: ConflictTable | None
    lane_neighbors: torch.Tensor | None
    entry_routes: torch.Tensor
    learned_routes: torch.Tensor
    learned_cells: torch.Tensor
    trip_length: float | None
    off_road_lateral: float
    speed_scale: float
    extent: tuple[float, float, float, float]
    junction_area: np.ndarray | None = None
    """``[Q, 2]`` polygon [m] of the junction surface, for drawing (``None``: no junction)."""
    control_neighbors: int = 10
    """How many nearest cars (by centre distance) the scripted controllers of each car look at
    (leaders, right of way, MOBIL, emergency braking), and the collision test."""
    rules: tuple[ScenarioRule, ...] = ()
    """The scenario's own traffic rules, applied by the world in this order."""

    def to(self, device: torch.device | str) -> ScenarioDef:
        """The scenario with every tensor on ``device``."""
        conf = self.conflicts
        if conf is not None:
            conf = ConflictTable(**{k: v.to(device) for k, v in vars(conf).items()})
        return ScenarioDef(
            name=self.name,
            network=self.network,
            routes=self.routes.to(device),
            conflicts=conf,
            lane_neighbors=None if self.lane_neighbors is None else self.lane_neighbors.to(device),
            entry_routes=self.entry_routes.to(device),
            learned_routes=self.learned_routes.to(device),
            learned_cells=self.learned_cells.to(device),
            trip_length=self.trip_length,
            off_road_lateral=self.off_road_lateral,
            speed_scale=self.speed_scale,
            extent=self.extent,
            junction_area=self.junction_area,
            control_neighbors=self.control_neighbors,
            rules=tuple(rule.to(device) for rule in self.rules),
        )


def pad_rows(rows: list[list[int]]) -> torch.Tensor:
    """``[len(rows), max_len]`` long tensor padded with -1."""
    k = max(len(r) for r in rows)
    return torch.tensor([r + [-1] * (k - len(r)) for r in rows], dtype=torch.long)
