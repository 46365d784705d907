r"""The ``mazone train`` and ``mazone eval`` commands: argument parsing and the two entry points.

``mazone train``: shared-policy PPO (rsl-rl) on a scenario, self-play or against a pool.
Every :class:`~mazone.policies.config.TrainConfig` field is a flag (``--learning-rate 3e-4``);
sources, later ones winning: the scenario's defaults, ``--config FILE.toml``, the flags.

Train examples::

    mazone train --scenario intersection --out runs/intersection
    mazone train --scenario highway --out runs/highway --env action_type='"meta"' --iterations 200
    mazone train --scenario intersection --out runs/pool --opponents pool --opponent-fraction 0.25
    mazone train --out runs/intersection --resume --iterations 300

``mazone eval``: success / collision / off-road / timeout rates of a policy, fixed seeds.

Eval examples::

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
from dataclasses import fields
from pathlib import Path

import torch

from mazone.core.compile import CompileError
from mazone.policies.checkpoint import Checkpoint, read_checkpoint
from mazone.policies.config import SCENARIOS, TrainConfig, default_config, field_default, load_toml

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


_CLI_SKIP = {"env", "mlp_hidden_dims", "opponent_checkpoints"}
"""Fields with their own flags (a table, lists) rather than one generated from the field."""


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """Add one ``--flag`` per :class:`TrainConfig` field (default ``None`` = not given)."""
    group = parser.add_argument_group("training config (overrides the scenario defaults and --config)")
    per_scenario = {sc: default_config(sc) for sc in SCENARIOS}
    for fld in fields(TrainConfig):
        if fld.name in _CLI_SKIP or fld.name == "scenario":
            continue
        default = field_default(fld)
        flag = "--" + fld.name.replace("_", "-")
        extra = fld.metadata.get("range") or fld.metadata.get("choices")
        # The default the run gets: the scenario's default config where it sets the key.
        values = {sc: getattr(c, fld.name) for sc, c in per_scenario.items()}
        if all(v == default for v in values.values()):
            shown = repr(default)
        else:
            shown = ", ".join(f"{sc} {v!r}" for sc, v in values.items())
        help_text = f"{fld.metadata['doc']} (default {shown}" + (f"; valid {extra})" if extra else ")")
        if isinstance(default, bool):
            group.add_argument(
                flag,
                dest=fld.name,
                action=argparse.BooleanOptionalAction,
                default=None,
                help=help_text,
            )
        else:
            group.add_argument(
                flag,
                dest=fld.name,
                type=type(default),
                choices=fld.metadata.get("choices"),
                default=None,
                help=help_text,
            )
    group.add_argument(
        "--mlp-hidden-dims",
        dest="mlp_hidden_dims",
        type=int,
        nargs="+",
        default=None,
        help="mlp: hidden layer widths (default 128 128)",
    )
    group.add_argument(
        "--opponent-checkpoints",
        dest="opponent_checkpoints",
        nargs="+",
        default=None,
        help="pool: extra checkpoint files always in the opponent pool",
    )
    group.add_argument(
        "--env",
        dest="env_overrides",
        metavar="KEY=VALUE",
        action="append",
        default=None,
        help="scenario config key for mazone.vector_env, e.g. --env traffic_density=0.5 (repeatable)",
    )


def explicit_flags(args: argparse.Namespace) -> list[str]:
    """Names of the training-config fields given on the command line."""
    given = [f.name for f in fields(TrainConfig) if getattr(args, f.name, None) is not None]
    if getattr(args, "env_overrides", None):
        given.append("env")
    return [name for name in given if name != "scenario"]


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """Scenario defaults, then ``args.config`` (TOML), then explicit flags. The scenario is
    ``args.scenario``, else the TOML file's ``scenario``, else ``"intersection"``."""
    values: dict[str, object] = load_toml(args.config) if getattr(args, "config", None) else {}
    scenario = getattr(args, "scenario", None)
    if scenario is not None and values.get("scenario", scenario) != scenario:
        raise ValueError(f"{args.config} sets scenario = {values['scenario']!r} but --scenario is {scenario!r}")
    scenario = scenario or values.get("scenario", "intersection")
    base = default_config(scenario).to_dict()
    source = ""
    if getattr(args, "config", None):
        source = str(args.config)
        env_table = values.pop("env", {})
        if not isinstance(env_table, dict):
            raise ValueError(f"'env' in {source} must be a table")
        base.update(values)
        base["env"] = {**base["env"], **env_table}
    for fld in fields(TrainConfig):
        value = getattr(args, fld.name, None)
        if fld.name != "scenario" and fld.name != "env" and value is not None:
            base[fld.name] = value
    for item in getattr(args, "env_overrides", None) or []:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--env expects KEY=VALUE, got {item!r}")
        base["env"] = {**base["env"], key: parse_value(raw)}
    return TrainConfig.from_dict(base, source=source)


def parse_value(raw: str) -> object:
    """A TOML scalar (``0.5``, ``true``, ``"meta"``) or, failing that, the raw string."""
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


def add_train_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the ``mazone train`` flags on ``parser``."""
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


def train_main(args: argparse.Namespace) -> int:
    """``mazone train``: run training; returns the process exit code."""
    from mazone.policies.runner import BEST_POLICY, FINAL_POLICY, train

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
        from mazone.policies.runner import LAST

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


def _read_last(out: str) -> Checkpoint:
    """The ``last.pt`` of the run in ``out``, read once (errors name the file)."""
    from mazone.policies.runner import LAST

    return read_checkpoint(Path(out) / LAST)


def add_eval_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the ``mazone eval`` flags on ``parser``."""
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


def eval_main(args: argparse.Namespace) -> int:
    """``mazone eval``: evaluate and print the figures; returns the process exit code."""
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
