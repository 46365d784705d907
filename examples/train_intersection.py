"""Self-play training on the intersection: one shared policy drives the 4 learned cars.

The default config first imitates the scripted controller (40 DAgger iterations, see
``mazone.policies.imitation``), then fine-tunes with rsl-rl PPO, anchored to the expert.

Run:  python examples/train_intersection.py [--iterations 150] [--out runs/example_intersection]

The training of ``mazone train --scenario intersection`` through the Python API, so you can change
any step: the config, the environment wrapper, the runner, the evaluation (it writes the run's
checkpoints and ``policy.pt``; ``mazone train`` also writes ``config.toml``).
"""

import argparse

from mazone.policies.config import default_config
from mazone.policies.eval import evaluate
from mazone.policies.loader import load_policy
from mazone.policies.runner import FINAL_POLICY, SelfPlayRunner, make_env

parser = argparse.ArgumentParser()
parser.add_argument("--iterations", type=int, default=150)
parser.add_argument("--out", default="runs/example_intersection")
args = parser.parse_args()
# torch's default thread count (2 on a 2-core machine): up to about 1.4x faster than 1 thread for
# this default in the machine's quiet minutes, about the same otherwise (docs/training.md, Throughput).

# 1. Config: the scenario defaults, changed where you like (every field is validated).
cfg = default_config("intersection").replace(iterations=args.iterations, num_learned=4)

# 2. Environment: mazone.vector_env (batched worlds) wrapped as an rsl-rl VecEnv. The intersection
#    default compiles the training engine (cfg.compile: about 10 s at the start with inductor's
#    on-disk cache; .replace(compile=False) runs it eagerly).
env = make_env(cfg)
print(f"{env.num_envs} learned cars in {cfg.num_worlds} worlds, obs {env.venv.obs_dim} features")

# 3. DAgger warm start, then rsl-rl's PPO through the self-play runner: every learned car shares
#    the current policy (cfg.imitation_iterations = 0 trains with PPO alone).
runner = SelfPlayRunner(env, cfg, out_dir=args.out)
runner.learn(cfg.iterations)
policy_path = runner.export_policy(f"{args.out}/{FINAL_POLICY}")

# 4. Evaluate through the PettingZoo env with fixed seeds (as `mazone eval`).
policy = load_policy(str(policy_path), "intersection")
result = evaluate(policy, "intersection", episodes=200, seed=0, num_learned=4)
print({k: round(v, 3) for k, v in result.items() if isinstance(v, float)})
