"""Self-play training on the highway with discrete meta actions (lane left / idle / lane right /
faster / slower) and a pool of frozen opponents.

The default config first imitates the scripted driver's meta decisions (40 DAgger iterations,
``MetaActions.expert``), then runs anchored PPO, validating the policy on 500 held-out trips after
DAgger and after every PPO iteration: the collision rate moves a lot from one PPO iteration to the
next (docs/training.md), so the validated pick ``best.pt`` is the policy to use.

Run:  python examples/train_highway.py [--iterations 10] [--out runs/example_highway]

A quarter of the learned cars is driven by snapshots of earlier checkpoints of this run (they act
on the road but are not trained on), the rest share the current policy.
"""

import argparse

import torch

from mazone.policies.config import default_config
from mazone.policies.eval import evaluate
from mazone.policies.loader import load_policy
from mazone.policies.runner import train

parser = argparse.ArgumentParser()
parser.add_argument("--iterations", type=int, default=10)
parser.add_argument("--out", default="runs/example_highway")
args = parser.parse_args()
torch.set_num_threads(1)

cfg = default_config("highway").replace(
    iterations=args.iterations,
    opponents="pool",
    opponent_fraction=0.25,
    save_interval=10,  # a new pool snapshot every 10 iterations
)
runner = train(cfg, args.out)  # writes checkpoints, history.json, tensorboard logs, policy.pt, best.pt

# The trained policy is evaluated with its own env config (meta actions); the scripted baseline
# drives with continuous commands, so its env keeps the default action type.
print("best validated iteration:", runner.best_validation)
policy = load_policy(f"{args.out}/best.pt", "highway")
scripted = load_policy("scripted", "highway")
baseline_env = {k: v for k, v in cfg.env.items() if k != "action_type"}
for name, p, env_config in (("trained", policy, cfg.env), ("scripted", scripted, baseline_env)):
    result = evaluate(p, "highway", episodes=200, seed=0, env_config=env_config)
    print(name, {k: round(v, 3) for k, v in result.items() if isinstance(v, float)})
