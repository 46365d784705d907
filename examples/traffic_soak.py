"""Scripted-traffic soak test: collisions, exits within 60 s and MOBIL lane changes.

    python examples/traffic_soak.py intersection --worlds 512 --steps 1200 --density 0.12
    python examples/traffic_soak.py intersection --right-of-way right_hand --density 0.2
    python examples/traffic_soak.py highway --worlds 512 --steps 1200 --density 0.6

``worlds x steps x dt`` simulated time (512 x 1200 x 0.1 s = 1,024 simulated minutes).
"""

import argparse
import json

import torch

from mazone.core.world import World
from mazone.scenarios.config import make_config
from mazone.scenarios.registry import build_scenario, scenario_names

parser = argparse.ArgumentParser()
parser.add_argument("scenario", choices=scenario_names())
parser.add_argument("--worlds", type=int, default=512)
parser.add_argument("--steps", type=int, default=1200)
parser.add_argument("--density", type=float, default=None, help="traffic_density (scenario default if omitted)")
parser.add_argument("--right-of-way", default=None, choices=("priority_road", "right_hand"))
parser.add_argument("--seed", type=int, default=1)
args = parser.parse_args()
torch.set_num_threads(1)
cfg = {"num_learned": 0}
if args.density is not None:
    cfg["traffic_density"] = args.density
if args.right_of_way:
    cfg["right_of_way"] = args.right_of_way
config = make_config(args.scenario, **cfg)
world = World(config, num_worlds=args.worlds, seed=args.seed, scenario=build_scenario(config))
world.reset(seed=args.seed, warmup_s=0.0)
collisions = 0
for _ in range(args.steps):
    world.step(torch.zeros(args.worlds, 0), torch.zeros(args.worlds, 0))
    collisions += int(world.hit.sum()) // 2
st = world.stats
print(
    json.dumps(
        {
            "scenario": args.scenario,
            "config": cfg,
            "simulated_minutes": args.worlds * args.steps * world.dt / 60,
            "collisions": collisions,
            "exited": st["scripted_exited"],
            "exited_within_60s_fraction": st["scripted_exited_60s"] / max(1, st["scripted_exited"]),
            "lane_changes": st["lane_changes"],
            "mean_speed_mps": float(world.state.speed[world.state.alive].mean()),
        }
    )
)
