"""highway-env's merge (``MergeEnv._make_road``): a two-lane highway (150 m before, 80 m converging,
80 m merge, 150 m after) and an on-ramp that joins from the right.

Routes: lane 0 (left) and lane 1 (right) from ``a`` to ``d`` (lane changes between them), and the
ramp ``j -> k -> b`` continued by a straight merge lane that mazone adds from the end of the ramp
into lane 1 over the 80 m merge section (highway-env's own ramp ends at an obstacle; its vehicles
change lanes). Ramp cars yield at the start of the merge section to lane-1 traffic (the conflict
machinery of :func:`mazone.core.geometry.conflicts.build_conflicts`, with the highway lane having priority).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import torch
from highway_env.envs.merge_env import MergeEnv
from highway_env.road.lane import LineType, StraightLane
from highway_env.road.road import RoadNetwork

from mazone.core.geometry.conflicts import build_conflicts
from mazone.core.geometry.road import RouteSpec, compile_routes
from mazone.core.scenario import ScenarioDef, pad_rows
from mazone.scenarios.config import MergeConfig

MERGE_LANE = ("b", "c", 3)
"""Key of mazone's merge lane (ramp end -> lane 1 at the end of the merge section)."""

_CACHE: dict[tuple, ScenarioDef] = {}


def make_network(speed_limit: float) -> RoadNetwork:
    """highway-env's merge network (speed limits set to ``speed_limit``) plus the merge lane."""
    holder = SimpleNamespace(
        config={"show_trajectories": False, "neighbour_vehicles_connected_lanes": False},
        np_random=np.random.default_rng(0),
    )
    MergeEnv._make_road(holder)  # type: ignore[arg-type]
    net = holder.road.network
    ramp_end = net.get_lane(("b", "c", 2)).position(0, 0)
    lane1_end = net.get_lane(("b", "c", 1)).position(net.get_lane(("b", "c", 1)).length, 0)
    c, s = LineType.CONTINUOUS, LineType.STRIPED
    net.add_lane(*MERGE_LANE[:2], StraightLane(ramp_end, lane1_end, line_types=(s, c)))
    for _, tos in net.graph.items():
        for _, lanes in tos.items():
            for lane in lanes:
                lane.speed_limit = speed_limit
    return net


def build(cfg: MergeConfig) -> ScenarioDef:
    key = (cfg.speed_limit,)
    if key in _CACHE:
        return _CACHE[key]
    net = make_network(cfg.speed_limit)
    highway = [(("a", "b", i), ("b", "c", i), ("c", "d", i)) for i in range(2)]
    ramp = (("j", "k", 0), ("k", "b", 0), MERGE_LANE, ("c", "d", 1))
    specs = []
    for entry, lanes in enumerate([*highway, ramp]):
        length = sum(net.get_lane(k).length for k in lanes)
        stop = sum(net.get_lane(k).length for k in lanes[:2]) if entry == 2 else float("inf")
        specs.append(
            RouteSpec(
                lanes=lanes,
                spawn_s=0.0,
                arrive_s=length - 20.0,
                end_s=length - 1.0,
                learned_spawn=(20.0, 120.0),
                entry=entry,
                stop_s=stop,
            )
        )
    routes = compile_routes(net, specs, ds=1.0)
    conflicts = build_conflicts(routes, "priority_road")
    # The highway lane has priority over the ramp; lane 0 never conflicts with it.
    prio = torch.zeros_like(conflicts.exists)
    prio[2, 1] = True
    conflicts.exists = conflicts.exists & (prio | prio.T)
    conflicts.b_has_priority = prio & conflicts.exists
    conflicts.tie = torch.zeros_like(prio)
    neighbors = torch.tensor([[-1, 1], [0, -1], [-1, -1]], dtype=torch.long)
    cells = [(k, 20.0 + 20.0 * b + 1.0, 20.0 + 20.0 * b + 5.0) for k in range(3) for b in range(5)]
    sd = ScenarioDef(
        name="merge",
        network=net,
        routes=routes,
        conflicts=conflicts,
        lane_neighbors=neighbors,
        entry_routes=pad_rows([[0], [1], [2]]),
        learned_routes=pad_rows([[0], [1], [2]]),
        learned_cells=torch.tensor(cells, dtype=torch.float32),
        trip_length=None,
        off_road_lateral=4.0,
        speed_scale=cfg.speed_limit * 1.3,
        extent=(0.0, 460.0, -4.0, 18.0),
        # The ramp's queue and the two lanes put more than 10 cars nearer than a standing car
        # 90 m ahead in the lane, which a car at 27 m/s must see to stop (10: collisions with
        # the end of a queue in the 1,024-minute soaks; 16: none).
        control_neighbors=16,
    )
    _CACHE[key] = sd
    return sd


__all__ = ["MERGE_LANE", "build", "make_network"]
