"""The 4-way intersection of highway-env's ``IntersectionEnv`` (same ``RoadNetwork``, built by its
own ``_make_road``): 100 m approaches, lane width 4 m, turn radii 9 m / 13 m, 10 m/s speed limit.

Routes: for each entry ``c`` (0 south, 1 west, 2 north, 3 east) a right turn, a straight crossing
and a left turn: ``o{c} -> ir{c} -> il{x} -> o{x}``. The stop line is the start of the intersection
lanes (``ir{c}``). A learned car arrives 25 m into its exit road (highway-env's ``exit_distance``).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import torch
from highway_env.envs.intersection_env import IntersectionEnv
from highway_env.road.road import RoadNetwork

from mazone.core.geometry.conflicts import build_conflicts
from mazone.core.geometry.road import RouteSpec, compile_routes
from mazone.core.scenario import ScenarioDef, pad_rows
from mazone.scenarios.config import IntersectionConfig

TURNS = {"right": -1, "straight": 2, "left": 1}
"""Exit corner offset of each turn (``(c + offset) % 4``), as in highway-env's road."""

_CACHE: dict[tuple, ScenarioDef] = {}

JUNCTION_HALF_WIDTH = 11.0
"""Half width of the junction square [m]: highway-env's ``outer_distance`` (turn radius 9 m + 2 m)."""


def make_network() -> RoadNetwork:
    """highway-env's intersection road network, built by ``IntersectionEnv._make_road``."""
    holder = SimpleNamespace(
        config={"show_trajectories": False, "neighbour_vehicles_connected_lanes": False},
        np_random=np.random.default_rng(0),
    )
    IntersectionEnv._make_road(holder)  # type: ignore[arg-type]
    return holder.road.network


def build(cfg: IntersectionConfig) -> ScenarioDef:
    """Compile the intersection for ``cfg`` (cached on the geometry-relevant keys)."""
    key = (cfg.right_of_way, tuple(cfg.routes))
    if key in _CACHE:
        return _CACHE[key]
    net = make_network()
    specs: list[RouteSpec] = []
    scripted_rows: list[list[int]] = []
    learned_rows: list[list[int]] = []
    for c in range(4):
        scripted_rows.append([])
        learned_rows.append([])
        for turn, off in TURNS.items():
            x = (c + off) % 4
            lanes = ((f"o{c}", f"ir{c}", 0), (f"ir{c}", f"il{x}", 0), (f"il{x}", f"o{x}", 0))
            approach = net.get_lane(lanes[0]).length
            inner = net.get_lane(lanes[1]).length
            exit_len = net.get_lane(lanes[2]).length
            specs.append(
                RouteSpec(
                    lanes=lanes,
                    spawn_s=40.0,
                    arrive_s=approach + inner + 25.0,
                    end_s=approach + inner + min(40.0, exit_len),
                    learned_spawn=(30.0, 90.0),
                    entry=c,
                    stop_s=approach,
                )
            )
            scripted_rows[c].append(len(specs) - 1)
            if turn in cfg.routes:
                learned_rows[c].append(len(specs) - 1)
    routes = compile_routes(net, specs)
    conflicts = build_conflicts(routes, cfg.right_of_way)
    # Learned spawn cells: 4 bins of 15 m on each approach, 30 .. 90 m along it.
    cells = [(c, 30.0 + 15.0 * b + 1.0, 30.0 + 15.0 * b + 4.0) for c in range(4) for b in range(4)]
    sd = ScenarioDef(
        name="intersection",
        network=net,
        routes=routes,
        conflicts=conflicts,
        lane_neighbors=None,
        entry_routes=pad_rows(scripted_rows),
        learned_routes=pad_rows(learned_rows),
        learned_cells=torch.tensor(cells, dtype=torch.float32),
        trip_length=None,
        off_road_lateral=4.0,
        speed_scale=15.0,
        extent=(-115.0, 115.0, -115.0, 115.0),
        junction_area=JUNCTION_HALF_WIDTH * np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]),
    )
    _CACHE[key] = sd
    return sd


__all__ = ["TURNS", "build", "make_network"]
