r"""``mazone eval``: success / collision / off-road / timeout rates of a policy, fixed seeds.

Examples::

    mazone eval --checkpoint pretrained --scenario intersection --episodes 500 --seed 0 --json
    mazone eval --checkpoint scripted --scenario highway --episodes 200 --backend vector
    mazone eval --checkpoint runs/a/policy.pt --scenario intersection \\
        --opponents pool --opponent-checkpoints runs/b/policy.pt pretrained --opponent-fraction 0.5
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import torch

from mazone.core.world import CompileError
from mazone.policies.config import SCENARIOS, parse_value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the ``eval`` flags on ``parser``."""
    parser.add_argument("--checkpoint", required=True, help="checkpoint path, 'scripted' or 'pretrained'")
    parser.add_argument("--scenario", choices=SCENARIOS, default="intersection", help="scenario")
    parser.add_argument("--episodes", type=int, default=500, help="car trips to evaluate")
    parser.add_argument("--seed", type=int, default=0, help="seed of env episode 0 (then +1 each)")
    parser.add_argument("--num-learned", type=int, default=4, help="learned cars per world")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--stochastic", action="store_true", help="sample actions instead of the mean / argmax")
    parser.add_argument(
        "--opponents",
        choices=("self", "pool"),
        default="self",
        help="'pool': a fraction of the learned cars is driven by --opponent-checkpoints",
    )
    parser.add_argument(
        "--opponent-checkpoints",
        nargs="+",
        default=[],
        help="opponent pool: checkpoint paths, 'pretrained' or 'scripted'",
    )
    parser.add_argument("--opponent-fraction", type=float, default=0.25, help="fraction of cars driven by the pool")
    parser.add_argument(
        "--env",
        dest="env_overrides",
        metavar="KEY=VALUE",
        action="append",
        default=None,
        help="scenario config key (default: the checkpoint's training env config); repeatable",
    )
    parser.add_argument(
        "--backend",
        choices=("pettingzoo", "vector"),
        default="pettingzoo",
        help="'pettingzoo': env episode j reset with seed + j (the reference); 'vector': all "
        "trips at once in mazone.vector_env worlds reset with --seed (much faster)",
    )
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")


def main(args: argparse.Namespace) -> int:
    """Evaluate and print the figures; returns the process exit code."""
    from mazone.policies.eval import (
        evaluate,
        evaluate_vector,
        load_opponents,
        policy_env_config,
    )
    from mazone.policies.loader import load_policy

    if args.threads < 1:
        print(f"mazone eval: error: --threads must be >= 1, got {args.threads}", file=sys.stderr)
        return 2
    torch.set_num_threads(args.threads)
    try:
        overrides = {}
        for item in args.env_overrides or []:
            key, sep, raw = item.partition("=")
            if not sep or not key:
                raise ValueError(f"--env expects KEY=VALUE, got {item!r}")
            overrides[key] = parse_value(raw)
        if args.opponents == "pool" and not args.opponent_checkpoints:
            raise ValueError("--opponents pool needs --opponent-checkpoints")
        policy = load_policy(args.checkpoint, args.scenario)
        opponents = load_opponents(args.opponent_checkpoints, args.scenario) if args.opponents == "pool" else []
        run = evaluate if args.backend == "pettingzoo" else evaluate_vector
        result = run(
            policy,
            args.scenario,
            episodes=args.episodes,
            seed=args.seed,
            num_learned=args.num_learned,
            env_config=policy_env_config(policy, overrides),
            opponents=opponents,
            opponent_fraction=args.opponent_fraction,
            deterministic=not args.stochastic,
        )
    except (ValueError, CompileError) as exc:
        print(f"mazone eval: error: {exc}", file=sys.stderr)
        return 2
    result = {
        "scenario": args.scenario,
        "checkpoint": args.checkpoint,
        "seed": args.seed,
        "opponents": args.opponent_checkpoints if args.opponents == "pool" else "self",
        "backend": args.backend,
        **result,
    }
    if args.json:
        print(json.dumps(_finite(result)))
        return 0
    print(f"{args.checkpoint} on {args.scenario}: {result['episodes']} trips, seed {args.seed}")
    for key in (
        "success_rate",
        "collision_rate",
        "off_road_rate",
        "timeout_rate",
        "mean_time_to_goal_s",
        "mean_speed_mps",
        "mean_return",
    ):
        print(f"  {key:<22} {result[key]:.4f}")
    return 0


def _finite(value: object) -> object:
    """NaN / inf -> None, so the output is strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite(v) for v in value]
    return value
