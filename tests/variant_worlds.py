"""Constructed worlds for the variant tests: an empty world and cars placed by hand."""

import numpy as np
import torch

from mazone.core.variant import Variant
from mazone.core.world import World
from mazone.scenarios.config import make_config
from mazone.scenarios.registry import build_scenario


def make(scenario="highway", num_scripted=6, **cfg):
    """One empty world (no spawning) with ``num_learned`` learned slots."""
    cfg.setdefault("num_learned", 1)
    config = make_config(scenario, num_scripted=num_scripted, traffic_density=0.0, **cfg)
    world = World(config, 1, "cpu", seed=0, scenario=build_scenario(config))
    world.reset(seed=0, warmup_s=0.0, spawn_learned=False)
    return world, Variant(world)


def place(world, slot, route, s, speed, accel=0.0):
    """Put a car on ``route`` at arc length ``s`` [m], centred, heading along the lane."""
    st, routes = world.state, world.routes
    r = torch.tensor([[route]])
    pos, head = routes.sample(r, torch.tensor([[float(s)]]))
    for name, value in (
        ("x", pos[0, 0, 0]),
        ("y", pos[0, 0, 1]),
        ("heading", head[0, 0]),
        ("speed", speed),
        ("accel", accel),
        ("prev_accel", accel),
        ("s", s),
        ("start_s", s),
        ("lateral", 0.0),
        ("heading_err", 0.0),
        ("odometer", 0.0),
    ):
        getattr(st, name)[0, slot] = float(value)
    st.route[0, slot] = route
    st.prev_route[0, slot] = route
    st.goal_s[0, slot] = s + 300.0 if world.scenario.trip_length else float(routes.arrive_s[route])
    st.alive[0, slot] = True
    st.vid[0, slot] = int(world.next_vid[0])
    st.age[0, slot] = 0
    world.next_vid[0] += 1
    world._refresh_control()


def step(world, variant, action):
    a = torch.as_tensor(action).reshape(1, world.num_learned, *np.shape(action)[1:])
    return variant.step(a)
