"""The ``mazone`` command line: the subcommands of each package's command-line module.

A subcommand is a module and the names of its two functions there: ``add_arguments(parser)``
(registers its flags) and ``main(args) -> int`` (runs it, returns the exit code).
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import threading
from typing import NamedTuple


class Command(NamedTuple):
    """One ``mazone`` subcommand."""

    module: str
    """The module that defines it (imported when the parser is built)."""
    add_arguments: str
    """Name of its ``(parser) -> None`` function in ``module``."""
    main: str
    """Name of its ``(args) -> int`` function in ``module``."""
    help: str
    """One line for ``mazone --help``."""


COMMANDS: dict[str, Command] = {
    "train": Command(
        "mazone.policies.cli", "add_train_arguments", "train_main", "train a shared policy with PPO (rsl-rl)"
    ),
    "eval": Command(
        "mazone.policies.cli", "add_eval_arguments", "eval_main", "evaluate a checkpoint, 'scripted' or 'pretrained'"
    ),
    "record": Command("mazone.viz.record_cli", "add_arguments", "main", "write a Rerun recording of an episode"),
    "explain": Command(
        "mazone.explain.cli", "add_arguments", "main", "attribution analysis report (Integrated Gradients)"
    ),
    "bench": Command("mazone.bench", "add_arguments", "main", "throughput / memory benchmark against highway-env"),
    "demo": Command(
        "mazone.demo", "add_arguments", "main", "quick demo: pretrained policy, eval figures, Rerun recording"
    ),
}
"""The subcommands by name."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mazone",
        description="mazone: multi-agent driving environments, shared-policy PPO, Rerun recordings "
        "with attributions. 'mazone demo' runs the shipped pretrained policy and writes a recording; "
        "'mazone COMMAND --help' describes a command.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for name, command in COMMANDS.items():
        p = sub.add_parser(name, help=command.help, description=command.help)
        try:
            mod = importlib.import_module(command.module)
        except ModuleNotFoundError as exc:
            if exc.name != command.module:
                raise
            p.set_defaults(_missing=f"'mazone {name}' is not available in this build ({exc})")
            continue
        getattr(mod, command.add_arguments)(p)
    return parser


def _terminate_as_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    missing = getattr(args, "_missing", None)
    if missing:
        parser.error(missing)
    command = COMMANDS[args.command]
    run = getattr(importlib.import_module(command.module), command.main)
    if threading.current_thread() is threading.main_thread():
        # A kill (a job scheduler's, `timeout`'s) ends a command as Ctrl-C does: the subcommands'
        # interrupt handling runs (a recording's temporary files removed, a training's resume hint)
        signal.signal(signal.SIGTERM, _terminate_as_interrupt)
    try:
        return int(run(args) or 0)
    except (OSError, ValueError) as exc:
        # A path that is a folder, exists already, cannot be written...: one line naming it, not a
        # traceback (MAZONE_DEBUG=1 re-raises). The subcommands catch their own ValueErrors first.
        if os.environ.get("MAZONE_DEBUG"):
            raise
        print(f"mazone {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
