"""A straight multi-lane highway: highway-env's ``RoadNetwork.straight_road_network``.

Lane ``0`` is the leftmost (highway-env's convention; ``y`` grows to the right of travel). Every lane
is a route; lane changes switch a car to the neighbouring route at the same arc length. Scripted
cars enter at the start of a random lane and leave at the end; learned cars are placed in the first
150 m and arrive after ``trip_length`` metres.
"""

from __future__ import annotations

import torch
from highway_env.road.road import RoadNetwork

from mazone.core.geometry.road import RouteSpec, compile_routes
from mazone.core.scenario import ScenarioDef, pad_rows
from mazone.scenarios.config import HighwayConfig

_CACHE: dict[tuple, ScenarioDef] = {}


def make_network(lanes: int, length: float, speed_limit: float) -> RoadNetwork:
    """highway-env's straight road with ``lanes`` lanes of ``length`` m at ``speed_limit`` m/s."""
    return RoadNetwork.straight_road_network(lanes, length=length, speed_limit=speed_limit)


def build(cfg: HighwayConfig) -> ScenarioDef:
    key = (cfg.lanes, cfg.road_length, cfg.speed_limit)
    if key in _CACHE:
        return _CACHE[key]
    net = make_network(cfg.lanes, cfg.road_length, cfg.speed_limit)
    specs = [
        RouteSpec(
            lanes=(("0", "1", k),),
            spawn_s=0.0,
            arrive_s=cfg.road_length,
            end_s=cfg.road_length - 1.0,
            learned_spawn=(20.0, 150.0),
            entry=k,
        )
        for k in range(cfg.lanes)
    ]
    routes = compile_routes(net, specs, ds=1.0)
    neighbors = torch.tensor(
        [[k - 1 if k > 0 else -1, k + 1 if k < cfg.lanes - 1 else -1] for k in range(cfg.lanes)],
        dtype=torch.long,
    )
    cells = [(k, 20.0 + 18.0 * b + 1.0, 20.0 + 18.0 * b + 5.0) for k in range(cfg.lanes) for b in range(7)]
    width = 4.0
    sd = ScenarioDef(
        name="highway",
        network=net,
        routes=routes,
        conflicts=None,
        lane_neighbors=neighbors,
        entry_routes=pad_rows([[k] for k in range(cfg.lanes)]),
        learned_routes=pad_rows([[k] for k in range(cfg.lanes)]),
        learned_cells=torch.tensor(cells, dtype=torch.float32),
        trip_length=float(cfg.trip_length),
        off_road_lateral=width,
        speed_scale=cfg.speed_limit * 1.3,
        extent=(0.0, cfg.road_length, -width, cfg.lanes * width),
    )
    _CACHE[key] = sd
    return sd
