"""``mazone train``: shared-policy PPO (rsl-rl) on a scenario, self-play or against a pool.

Examples::

    mazone train --scenario intersection --out runs/intersection
    mazone train --scenario highway --out runs/highway --env action_type='"meta"' --iterations 200
    mazone train --scenario intersection --out runs/pool --opponents pool --opponent-fraction 0.25
    mazone train --out runs/intersection --resume --iterations 300
"""

from __future__ import annotations

import argparse
import sys

import torch

from mazone.core.world import CompileError
from mazone.policies.config import (
    SCENARIOS,
    add_config_arguments,
    config_from_args,
    explicit_flags,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the ``train`` flags on ``parser``."""
    parser.add_argument(
        "--scenario",
        choices=SCENARIOS,
        default=None,
        help="scenario (default: the --config file's, else intersection; with --resume: the run's own)",
    )
    parser.add_argument("--out", required=True, help="run folder (checkpoints, logs, policy.pt)")
    parser.add_argument("--config", default=None, help="training config TOML file")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out from its last checkpoint (--iterations = new total)",
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch CPU threads (default: torch's choice)",
    )
    add_config_arguments(parser)


def main(args: argparse.Namespace) -> int:
    """Run training; returns the process exit code."""
    from mazone.policies.train import BEST_POLICY, FINAL_POLICY, train

    if args.threads is not None:
        if args.threads < 1:
            print(f"mazone train: error: --threads must be >= 1, got {args.threads}", file=sys.stderr)
            return 2
        torch.set_num_threads(args.threads)
    try:
        log = lambda line: print(line, flush=True)  # noqa: E731
        if args.resume:
            extra = [n for n in explicit_flags(args) if n not in ("iterations", "compile")]
            if extra or args.config:
                raise ValueError(
                    "--resume continues with the run's stored config; only --iterations and "
                    f"--compile / --no-compile may be given (got {extra + (['--config'] if args.config else [])})"
                )
            last = _read_last(args.out)
            stored = str(last["scenario"])
            if args.scenario is not None and args.scenario != stored:
                raise ValueError(
                    f"--scenario {args.scenario!r}: the run in {args.out!r} trains {stored!r} (--resume continues it)"
                )
            args.scenario = stored
            runner = train(
                None, args.out, resume=True, iterations=args.iterations, log=log, _last=last, compile=args.compile
            )
        else:
            cfg = config_from_args(args)
            args.scenario = cfg.scenario
            runner = train(cfg, args.out, log=log)
    except (ValueError, CompileError) as exc:
        print(f"mazone train: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        from pathlib import Path

        from mazone.policies.train import LAST

        if (Path(args.out) / LAST).exists():
            hint = f"continue with: mazone train --out {args.out} --resume"
        else:  # interrupted before the first iteration (DAgger or PPO) finished
            hint = "no checkpoint was written yet (the first iteration had not finished): start the run again"
        print(f"mazone train: interrupted; {hint}", file=sys.stderr)
        return 130
    print(f"final policy: {args.out}/{FINAL_POLICY} (iteration {runner.iteration})")
    best = runner.best_validation
    if best is not None:
        print(
            f"best validated policy: {args.out}/{BEST_POLICY} (iteration {int(best['iteration'])}, success "
            f"{best['validation_success_rate']:.1%}, collision {best['validation_collision_rate']:.1%} on the "
            f"validation trips)"
        )
    return 0


def _read_last(out: str) -> dict:
    """The ``last.pt`` of the run in ``out``, read once (errors name the file)."""
    from pathlib import Path

    from mazone.policies.checkpoint import read_checkpoint
    from mazone.policies.train import LAST

    return read_checkpoint(Path(out) / LAST)
