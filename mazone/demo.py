"""``mazone demo``: the shipped pretrained policy on the intersection: eval figures and a Rerun recording.

Runs ``mazone eval --checkpoint pretrained`` on a few fixed-seed episodes, then
``mazone record --checkpoint pretrained --attributions`` into ``--out`` (open it with ``rerun FILE``).
A scenario without a shipped policy runs the ``scripted`` baseline instead (no attributions: it has
no network to explain).
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mazone.scenarios.registry import scenario_names

    parser.add_argument("--scenario", default="intersection", choices=scenario_names())
    parser.add_argument("--episodes", type=int, default=10, help="evaluation episodes (>= 1)")
    parser.add_argument("--steps", type=int, default=300, help="recorded env steps (>= 1)")
    parser.add_argument("--out", default="mazone_demo.rrd", help="Rerun recording to write")
    parser.add_argument("--seed", type=int, default=0)


def main(args: argparse.Namespace) -> int:
    import sys
    from pathlib import Path

    from mazone.cli import main as cli_main

    # The recording's arguments are checked before the evaluation runs (record checks them too).
    out = Path(args.out)
    problem = None
    if out.suffix != ".rrd":
        problem = f"--out must end in .rrd, got {args.out!r}"
    elif out.is_dir():
        problem = f"--out {args.out!r} is a folder (name a .rrd file)"
    elif args.steps < 1 or args.episodes < 1:
        problem = f"--steps and --episodes must be >= 1, got {args.steps} and {args.episodes}"
    if problem:
        print(f"mazone demo: error: {problem}", file=sys.stderr)
        return 2
    from mazone.policies.loader import pretrained_path

    shipped = pretrained_path(args.scenario).is_file()
    checkpoint = "pretrained" if shipped else "scripted"
    common = ["--checkpoint", checkpoint, "--scenario", args.scenario, "--seed", str(args.seed)]
    print(f"== mazone eval: {checkpoint} {args.scenario} policy, {args.episodes} episodes ==", flush=True)
    rc = cli_main(["eval", *common, "--episodes", str(args.episodes)])
    if rc:
        return rc
    overlays = " with attribution overlays" if shipped else ""
    print(f"== mazone record: {args.steps} steps{overlays} -> {args.out} ==", flush=True)
    record = ["record", *common, "--steps", str(args.steps), "--out", args.out]
    rc = cli_main(record + (["--attributions"] if shipped else []))
    if rc == 0:
        print(f"open the recording with: rerun {args.out}")
    return rc
