"""``mazone record``: write a Rerun recording (``.rrd``) of a policy driving a scenario.

Example::

    mazone record --checkpoint pretrained --scenario intersection --steps 300 --attributions
    rerun run.rrd

The recording holds the road, every car (learned and scripted), trails, routes, events, per-agent
time series (speed, actions, action probabilities, every reward term) and, with
``--attributions``, Integrated Gradients overlays; entity paths are listed in
:mod:`mazone.viz.rerun_logger`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from mazone.core.compile import CompileError
from mazone.scenarios.registry import scenario_names
from mazone.viz.rerun_logger import partial_path
from mazone.viz.rollout import BASELINE_CHOICES, record_policy


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--checkpoint",
        default="pretrained",
        help="checkpoint path written by 'mazone train', 'scripted' or 'pretrained' (default: pretrained; "
        "shipped for intersection and highway)",
    )
    parser.add_argument("--scenario", default="intersection", choices=scenario_names())
    parser.add_argument("--steps", type=int, default=300, help="env steps to record (>= 1)")
    parser.add_argument("--out", default="run.rrd", help="output .rrd file")
    parser.add_argument(
        "--attributions",
        action="store_true",
        help="log Integrated Gradients overlays, the feature bar chart and decision texts",
    )
    parser.add_argument("--seed", type=int, default=0, help="reset seed of the first episode")
    parser.add_argument("--num-learned", type=int, default=None, help="learned cars (default: the scenario's)")
    parser.add_argument("--ig-steps", type=int, default=32, help="IG quadrature points per attribution (>= 1)")
    parser.add_argument("--baseline", default="auto", choices=BASELINE_CHOICES)
    parser.add_argument(
        "--explain-output",
        type=int,
        default=0,
        help="continuous policies: the action component explained (0 = acceleration)",
    )
    parser.add_argument("--stochastic", action="store_true", help="sample actions instead of the mean / argmax")
    parser.add_argument("--json", action="store_true", help="print a JSON summary")


def main(args: argparse.Namespace) -> int:
    from mazone.policies.loader import load_policy

    if args.steps < 1:
        print(f"mazone record: --steps must be >= 1, got {args.steps}", file=sys.stderr)
        return 2
    if Path(args.out).suffix != ".rrd":
        print(f"mazone record: --out must be a .rrd file, got {args.out!r}", file=sys.stderr)
        return 2
    # one world of tiny batches: extra threads cost more than they give
    torch.set_num_threads(1)
    partial = partial_path(args.out)
    stale = partial.stat().st_mtime_ns if partial.exists() else None
    try:
        policy = load_policy(args.checkpoint, args.scenario)
        summary = record_policy(
            policy,
            args.scenario,
            args.out,
            args.steps,
            num_learned=args.num_learned,
            seed=args.seed,
            attributions=args.attributions,
            ig_steps=args.ig_steps,
            baseline=args.baseline,
            explain_output=args.explain_output,
            deterministic=not args.stochastic,
        )
    except (ValueError, OSError, KeyboardInterrupt, CompileError) as exc:
        fresh = partial.exists() and partial.stat().st_mtime_ns != stale
        kept = f"; the steps recorded so far are in {partial}" if fresh else ""
        if isinstance(exc, KeyboardInterrupt):
            print(f"mazone record: interrupted, {args.out} left as it was{kept}", file=sys.stderr)
            return 130
        print(f"mazone record: {exc}{kept}", file=sys.stderr)
        return 2
    result = {
        "out": str(args.out),
        "scenario": args.scenario,
        "checkpoint": args.checkpoint,
        "steps": summary.steps,
        "episodes": summary.episodes,
        "agents": summary.agents,
        "events": summary.events,
        "attributions": summary.attributions,
        "baseline": summary.baseline,
        "seconds": round(summary.seconds, 3),
    }
    if args.json:
        print(json.dumps(result))
    else:
        events = ", ".join(f"{k} {v}" for k, v in sorted(summary.events.items())) or "none"
        print(
            f"wrote {args.out}: {summary.steps} steps, {summary.episodes} episode(s), "
            f"{summary.agents} learned cars, events: {events}, "
            f"{summary.attributions} attributions, {summary.seconds:.1f} s "
            f"(view it: rerun {args.out})"
        )
    return 0
