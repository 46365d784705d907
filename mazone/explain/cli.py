"""``mazone explain``: the highway paper's attribution analysis of a policy, in one command.

    mazone explain --checkpoint PATH|pretrained --scenario highway --samples 5000 --out report/
                   [--seed 0] [--steps 50] [--baseline empty_road|zeros]

Rolls the policy over random scenarios (``mazone.vector_env`` with the env config the policy was
trained with), keeps every ``--every``-th step of each car, attributes each decision with
Integrated Gradients against the baseline, runs the statistics and model checks, and writes
``OUT/report.html``, ``OUT/stats.json``, ``OUT/samples.csv`` and PNG figures.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from mazone.core.compile import CompileError
from mazone.explain.attribution import BASELINES
from mazone.explain.ig import PRECISIONS
from mazone.scenarios.registry import scenario_names

__all__ = ["add_arguments", "main"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the ``mazone explain`` options on ``parser``."""
    parser.add_argument("--checkpoint", required=True, help="checkpoint written by 'mazone train', or 'pretrained'")
    parser.add_argument("--scenario", default="highway", choices=scenario_names(), help="scenario (default highway)")
    parser.add_argument("--samples", type=int, default=5000, help="decision samples to analyze")
    parser.add_argument("--out", required=True, help="output folder of the report")
    parser.add_argument("--seed", type=int, default=0, help="seed of the scenarios")
    parser.add_argument("--steps", type=int, default=50, help="Integrated Gradients steps")
    parser.add_argument(
        "--max-steps",
        type=int,
        default=None,
        help="IG steps for the samples whose first pass did not converge (|delta| > 5 %% of the "
        "summed |attributions| + 1e-3), refined 4x at a time (default 16 x --steps; = --steps: no refinement)",
    )
    parser.add_argument(
        "--baseline", default="empty_road", choices=BASELINES, help="IG baseline (default: the scenario's empty road)"
    )
    parser.add_argument("--num-worlds", type=int, default=64, help="parallel worlds to roll")
    parser.add_argument(
        "--every", type=int, default=10, help="keep every N-th step of each car (temporal independence)"
    )
    parser.add_argument(
        "--action-dim", type=int, default=0, help="explained action dimension of a continuous policy (0 = accel)"
    )
    parser.add_argument(
        "--stochastic", action="store_true", help="sample actions instead of the mean / most likely action"
    )
    parser.add_argument(
        "--precision",
        default="float32",
        choices=PRECISIONS,
        help="IG arithmetic (bfloat16: faster, ~1 %% gradient error)",
    )
    parser.add_argument(
        "--expectations", default=None, help="TOML file with [[expectation]] tables replacing the default table"
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch CPU threads (default 1: the batched ops here are small, and "
        "extra threads cost more than they give on a busy machine)",
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    parser.add_argument("--json", action="store_true", help="print a JSON summary (paths, timings, findings) on stdout")


def _validate(args: argparse.Namespace) -> None:
    for name, low in (("samples", 3), ("steps", 1), ("num_worlds", 1), ("every", 1), ("threads", 1)):
        value = getattr(args, name)
        if value < low:
            raise ValueError(f"--{name.replace('_', '-')} must be >= {low}, got {value}")
    if args.max_steps is not None and args.max_steps < args.steps:
        raise ValueError(f"--max-steps must be >= --steps ({args.steps}), got {args.max_steps}")


def _check_out(out: str) -> None:
    """``--out`` is (or can be made) a writable folder: checked before the minutes of work."""
    import tempfile
    from pathlib import Path

    path = Path(out)
    if path.exists() and not path.is_dir():
        raise ValueError(f"--out {out!r} is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".mazone-write-check-"):
            pass
    except OSError as exc:
        raise ValueError(f"--out {out!r} is not a writable folder ({exc.strerror or exc})") from None


def main(args: argparse.Namespace) -> int:
    """Run the analysis and write the report; returns the process exit code."""
    import torch

    import mazone
    from mazone.explain.analysis import analyze
    from mazone.explain.checks import DEFAULT_EXPECTATIONS, load_expectations
    from mazone.explain.collect import attribute, policy_is_discrete, rollout
    from mazone.explain.report import write_report
    from mazone.policies.eval import policy_env_config
    from mazone.policies.loader import load_policy

    try:
        _validate(args)
        torch.set_num_threads(args.threads)
        expectations = load_expectations(args.expectations) if args.expectations else DEFAULT_EXPECTATIONS
        policy = load_policy(args.checkpoint, args.scenario)
        if policy.actor is None:
            raise ValueError(
                "--checkpoint must be a trained policy (a path or 'pretrained'); "
                "the scripted controller has no network to explain"
            )
        discrete = policy_is_discrete(policy)
        if discrete and args.action_dim != 0:
            raise ValueError(
                f"--action-dim applies to continuous policies; this {policy.action_type!r} policy is "
                f"explained by the probability of the action it takes"
            )
        n_act = (getattr(policy, "checkpoint", None) or {}).get("spaces", {}).get("num_actions")
        if not discrete and n_act is not None and not 0 <= args.action_dim < int(n_act):
            raise ValueError(f"--action-dim must be in [0, {int(n_act)}) for this policy, got {args.action_dim}")
        _check_out(args.out)  # (after the checks above: a refused command creates no folder)
        venv = mazone.vector_env(
            args.scenario,
            num_worlds=args.num_worlds,
            seed=args.seed,
            final_observation=False,
            **policy_env_config(policy),
        )
    except (ValueError, CompileError) as exc:
        print(f"mazone explain: error: {exc}", file=sys.stderr)
        return 2
    progress = not args.no_progress
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    data = rollout(
        venv,
        policy,
        args.samples,
        every=args.every,
        seed=args.seed,
        deterministic=not args.stochastic,
        progress=progress,
    )
    timings["collect_s"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    samples = attribute(
        data,
        policy,
        venv,
        baseline=args.baseline,
        steps=args.steps,
        action_dim=args.action_dim,
        precision=args.precision,
        progress=progress,
        max_steps=args.max_steps,
    )
    timings["attribution_s"] = time.perf_counter() - t1
    samples.meta.update(
        {
            "checkpoint": str(args.checkpoint),
            "scenario": args.scenario,
            "seed": args.seed,
            "every": args.every,
            "raw_from_env": samples.raw_from_env,
        }
    )
    t2 = time.perf_counter()
    stats = analyze(samples, expectations=expectations, seed=args.seed)
    timings["statistics_s"] = time.perf_counter() - t2
    stats["summary"].update({k: round(v, 3) for k, v in timings.items()})
    t3 = time.perf_counter()
    paths = write_report(samples, stats, args.out)
    timings["report_s"] = time.perf_counter() - t3
    timings["total_s"] = time.perf_counter() - t0
    result = {
        "out": str(args.out),
        "files": sorted(p.name for p in paths.values()),
        "samples": len(samples),
        "dead_inputs": [d["feature"] for d in stats["dead_inputs"]],
        "misnormalized_inputs": [f"{m['feature']} ({m['kind']})" for m in stats["misnormalized_inputs"]],
        "expectations": {e["name"]: e["status"] for e in stats["expectations"]},
        "delta_abs_max": stats["summary"]["delta_abs_max"],
        "ig_converged_fraction": stats["summary"]["ig_converged_fraction"],
        **{k: round(v, 3) for k, v in timings.items()},
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(f"wrote {paths['report.html']} ({len(samples)} samples, {timings['total_s']:.1f} s)")
        print(
            f"dead inputs: {result['dead_inputs'] or 'none'}; mis-normalized inputs: "
            f"{result['misnormalized_inputs'] or 'none'}"
        )
        for name, status in result["expectations"].items():
            print(f"expectation {name}: {status}")
    return 0
