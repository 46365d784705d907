"""``mazone demo``: the shipped pretrained policy on the intersection: eval figures and a Rerun recording.

Runs ``mazone eval --checkpoint pretrained`` on a few fixed-seed episodes, then
``mazone record --checkpoint pretrained --attributions`` into ``--out`` (open it with ``rerun FILE``).
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="intersection", choices=("intersection", "highway"))
    parser.add_argument("--episodes", type=int, default=10, help="evaluation episodes (>= 1)")
    parser.add_argument("--steps", type=int, default=300, help="recorded env steps (>= 1)")
    parser.add_argument("--out", default="mazone_demo.rrd", help="Rerun recording to write")
    parser.add_argument("--seed", type=int, default=0)


def main(args: argparse.Namespace) -> int:
    from mazone.cli import main as cli_main

    common = ["--checkpoint", "pretrained", "--scenario", args.scenario, "--seed", str(args.seed)]
    print(f"== mazone eval: pretrained {args.scenario} policy, {args.episodes} episodes ==", flush=True)
    rc = cli_main(["eval", *common, "--episodes", str(args.episodes)])
    if rc:
        return rc
    print(f"== mazone record: {args.steps} steps with attribution overlays -> {args.out} ==", flush=True)
    rc = cli_main(["record", *common, "--steps", str(args.steps), "--attributions", "--out", args.out])
    if rc == 0:
        print(f"open the recording with: rerun {args.out}")
    return rc
