"""The ``mazone`` command line: one subcommand per module, imported lazily.

Each subcommand module defines ``add_arguments(parser)`` and ``main(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import threading

COMMANDS: dict[str, tuple[str, str]] = {
    "train": ("mazone.policies.train_cli", "train a shared policy with PPO (rsl-rl)"),
    "eval": ("mazone.policies.eval_cli", "evaluate a checkpoint, 'scripted' or 'pretrained'"),
    "record": ("mazone.viz.record_cli", "write a Rerun recording of an episode"),
    "explain": ("mazone.explain.cli", "attribution analysis report (Integrated Gradients)"),
    "bench": ("mazone.bench", "throughput / memory benchmark against highway-env"),
    "demo": ("mazone.demo", "quick demo: pretrained policy, eval figures, Rerun recording"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mazone",
        description="mazone: multi-agent driving environments, shared-policy PPO, Rerun recordings "
        "with attributions. 'mazone demo' runs the shipped pretrained policy and writes a recording; "
        "'mazone COMMAND --help' describes a command.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            p.set_defaults(_missing=f"'mazone {name}' is not available in this build ({exc})")
            continue
        mod.add_arguments(p)
    return parser


def _terminate_as_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    missing = getattr(args, "_missing", None)
    if missing:
        parser.error(missing)
    mod = importlib.import_module(args._module)
    if threading.current_thread() is threading.main_thread():
        # A kill (a job scheduler's, `timeout`'s) ends a command as Ctrl-C does: the subcommands'
        # interrupt handling runs (a recording's temporary files removed, a training's resume hint)
        signal.signal(signal.SIGTERM, _terminate_as_interrupt)
    try:
        return int(mod.main(args) or 0)
    except (OSError, ValueError) as exc:
        # A path that is a folder, exists already, cannot be written...: one line naming it, not a
        # traceback (MAZONE_DEBUG=1 re-raises). The subcommands catch their own ValueErrors first.
        if os.environ.get("MAZONE_DEBUG"):
            raise
        print(f"mazone {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
