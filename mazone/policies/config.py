"""Typed training configuration for ``mazone train``: PPO, network, self-play and run settings.

:class:`TrainConfig` is frozen and validated; every field documents itself (``metadata["doc"]``)
with its valid range or choices. Sources, later ones winning: the per-scenario defaults
(:func:`default_config`), a TOML file (top-level keys are fields, the ``[env]`` table holds the
scenario's own config keys), then command-line flags (``--learning-rate 3e-4`` for
``learning_rate``; :func:`mazone.policies.cli.add_config_arguments`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import MISSING, Field, asdict, dataclass, field, fields
from pathlib import Path
from typing import TypeVar

from mazone.core.config import coerce_number_field, plain_number
from mazone.scenarios.registry import scenario_names
from mazone.tomlfile import read_toml

SCENARIOS = scenario_names()
"""Scenarios a run can train on: every registered one."""
NETWORKS = ("residual_set", "mlp")
OPPONENTS = ("self", "pool")


ACTIVATIONS: tuple[str, ...] = (
    "elu", "selu", "relu", "crelu", "lrelu", "tanh", "sigmoid", "softplus", "gelu", "swish", "mish", "identity",
)  # fmt: skip
"""rsl-rl 5.5's ``resolve_nn_activation`` names."""


FieldValue = TypeVar("FieldValue")
"""The type of one :class:`TrainConfig` field."""


def _f(  # noqa: A002
    default: FieldValue,
    doc: str,
    range: tuple[float, float] | None = None,
    choices: tuple[str, ...] | None = None,
) -> FieldValue:
    """A :class:`TrainConfig` field: its default, its documentation (``--help``, the docs) and its
    valid range or choices (checked by :func:`_check_field`)."""
    meta: dict[str, object] = {"doc": doc}
    if range is not None:
        meta["range"] = range
    if choices is not None:
        meta["choices"] = choices
    if isinstance(default, (dict, list, tuple)):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    return field(default=default, metadata=meta)


ENGINE_ARGS = {
    "scenario": "use --scenario / scenario=",
    "num_learned": "use --num-learned / num_learned=",
    "num_worlds": "evaluation sizes the worlds from the number of trips",
    "seed": "use --seed / seed=",
    "device": "evaluation runs on the CPU",
    "final_observation": "evaluation sets it",
}
"""Arguments of the env constructors that training and evaluation set themselves (not scenario config keys)."""


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on (stored inside every checkpoint)."""

    scenario: str = _f("intersection", "scenario to train on", choices=SCENARIOS)
    seed: int = _f(0, "seed of the engine, the torch RNG and the opponent sampler", range=(0, 2**31 - 1))
    num_worlds: int = _f(256, "parallel worlds W (rows = W x num_learned)", range=(1, 65536))
    num_learned: int = _f(4, "learned cars per world", range=(1, 64))
    env: dict[str, object] = _f({}, "scenario config keys passed to mazone.vector_env (e.g. traffic_density)")
    iterations: int = _f(200, "PPO iterations (rollout + update)", range=(1, 1_000_000))
    num_steps_per_env: int = _f(32, "rollout steps per row and iteration", range=(1, 4096))
    save_interval: int = _f(25, "iterations between checkpoints (the last is always saved)", range=(1, 1_000_000))
    device: str = _f("cpu", "torch device of the engine and the networks")
    compile: bool = _f(
        False,
        "compile the training worlds' engine with torch.compile (mazone.vector_env's compile key, for the "
        "rollouts of DAgger and PPO only; validation, evaluation and recordings run the [env] config): "
        "faster steps after a one-off compile when the run starts (shorter with inductor's on-disk cache)",
    )
    # PPO (rsl_rl.algorithms.PPO)
    learning_rate: float = _f(1e-3, "Adam learning rate (initial value for 'adaptive')", range=(1e-7, 1.0))
    schedule: str = _f("adaptive", "'adaptive' (KL-driven) or 'fixed' learning rate", choices=("adaptive", "fixed"))
    desired_kl: float = _f(0.01, "target KL divergence of the adaptive schedule", range=(1e-5, 1.0))
    num_learning_epochs: int = _f(3, "PPO epochs per iteration", range=(1, 100))
    num_mini_batches: int = _f(4, "mini-batches per epoch", range=(1, 1024))
    clip_param: float = _f(0.2, "PPO ratio clip", range=(0.01, 1.0))
    gamma: float = _f(0.998, "discount per step (the highway paper: 0.998)", range=(0.0, 1.0))
    lam: float = _f(0.95, "GAE lambda", range=(0.0, 1.0))
    value_loss_coef: float = _f(1.0, "value loss weight", range=(0.0, 100.0))
    entropy_coef: float = _f(0.01, "entropy bonus weight", range=(0.0, 1.0))
    max_grad_norm: float = _f(1.0, "gradient norm clip", range=(1e-3, 100.0))
    init_std: float = _f(0.6, "initial action std of the Gaussian head (continuous actions)", range=(1e-3, 10.0))
    # DAgger warm start (mazone.policies.imitation)
    imitation_iterations: int = _f(
        0,
        "DAgger iterations before PPO: the actor imitates the scripted controller on the states it "
        "visits itself, the critic fits its returns (0: off; continuous or meta actions, which have an expert)",
        range=(0, 100_000),
    )
    imitation_updates: int = _f(200, "DAgger: Adam steps per iteration", range=(1, 1_000_000))
    imitation_batch_size: int = _f(2048, "DAgger: samples per Adam step", range=(1, 1_000_000))
    imitation_learning_rate: float = _f(1e-3, "DAgger: Adam learning rate", range=(1e-7, 1.0))
    imitation_noise: float = _f(
        0.1,
        "DAgger: continuous: std of the noise on the policy's mean action in its rollouts; "
        "discrete: probability of sampling instead of the most likely action",
        range=(0.0, 10.0),
    )
    imitation_anchor_updates: int = _f(
        0,
        "PPO phase: actor regression steps towards the expert's actions on each rollout's states, "
        "after every PPO update (0: off; needs an expert, like imitation_iterations)",
        range=(0, 1_000_000),
    )
    imitation_class_balance: float = _f(
        0.0,
        "DAgger and anchor, discrete actions: weight each expert action's cross-entropy by "
        "frequency ** -x over the labelled states (0: plain cross-entropy; 1: inverse frequency), so "
        "that rare decisions (lane changes) are not drowned by IDLE",
        range=(0.0, 2.0),
    )
    imitation_reset_interval: int = _f(
        0,
        "DAgger: reset every world at the start of every N-th policy-driven iteration, so that the "
        "policy also learns from the states after a reset (all learned cars placed at once), which "
        "evaluation episodes start from and per-slot respawns never produce (0: never)",
        range=(0, 100_000),
    )
    imitation_buffer: int = _f(8, "DAgger: most recent iterations whose labelled states are kept", range=(1, 10_000))
    # validation (checkpoint selection on held-out trips)
    validation_episodes: int = _f(
        0,
        "after DAgger and every validation_interval PPO iterations, evaluate the deterministic policy "
        "on this many trips (mazone eval --backend vector) and keep the best by success rate as "
        "OUT/best.pt (0: off)",
        range=(0, 1_000_000),
    )
    validation_interval: int = _f(1, "PPO iterations between validations", range=(1, 1_000_000))
    validation_seed: int = _f(
        900_001,
        "seed of the validation trips; keep it apart from the seeds figures are reported on "
        "(mazone eval uses 0 by default)",
        range=(0, 2**31 - 1),
    )
    # network
    network: str = _f("residual_set", "actor/critic network", choices=NETWORKS)
    encoder_dim: int = _f(16, "residual_set: width of each part encoder", range=(1, 4096))
    hidden_dim: int = _f(32, "residual_set: width of the residual trunk", range=(1, 4096))
    num_residual_blocks: int = _f(3, "residual_set: residual blocks (the paper uses 3)", range=(0, 64))
    mlp_hidden_dims: tuple[int, ...] = _f((128, 128), "mlp: hidden layer widths")
    activation: str = _f("elu", "activation function (rsl-rl names)", choices=ACTIVATIONS)
    obs_normalization: bool = _f(False, "normalize inputs with running statistics")
    # self-play
    opponents: str = _f(
        "self",
        "'self': every learned car runs the current policy; 'pool': a fraction of the learned "
        "slots is driven by frozen snapshots sampled from earlier checkpoints (not trained on)",
        choices=OPPONENTS,
    )
    opponent_fraction: float = _f(0.25, "pool: fraction of learned rows driven by snapshots", range=(0.0, 0.95))
    pool_size: int = _f(8, "pool: most recent checkpoints the snapshots are sampled from", range=(1, 10_000))
    opponent_resample_interval: int = _f(5, "pool: iterations between snapshot draws", range=(1, 1_000_000))
    opponent_checkpoints: tuple[str, ...] = _f((), "pool: extra checkpoint files always in the pool")
    # visual debugging
    record_every: int = _f(
        0,
        "write a Rerun recording of one evaluation episode to OUT/recordings every N iterations (0: off)",
        range=(0, 1_000_000),
    )
    record_steps: int = _f(200, "env steps of each --record-every recording", range=(1, 100_000))

    def __post_init__(self) -> None:
        for fld in fields(self):
            value = coerce_number_field(self, fld)
            _check_field(fld, value)
        if not isinstance(self.env, dict):
            raise ValueError(f"config key 'env' must be a table of scenario keys (got {self.env!r})")
        engine = sorted(k for k in self.env if k in ENGINE_ARGS)
        if engine:  # env constructor arguments, not scenario config keys
            top = sorted(k for k in engine if k in {f.name for f in fields(self)})
            where = f"; set {top} at the top level of the training config" if top else ""
            raise ValueError(f"[env] holds scenario config keys, not {engine} (training sets them{where})")
        widths = [plain_number(w) for w in self.mlp_hidden_dims]
        if not widths or any(isinstance(w, bool) or not isinstance(w, int) or w < 1 for w in widths):
            raise ValueError(
                f"config key 'mlp_hidden_dims' must be a list of positive integer widths (got {self.mlp_hidden_dims!r})"
            )
        object.__setattr__(self, "mlp_hidden_dims", tuple(widths))
        if not all(isinstance(c, (str, Path)) for c in self.opponent_checkpoints):
            raise ValueError(
                f"config key 'opponent_checkpoints' must be a list of file paths (got {self.opponent_checkpoints!r})"
            )
        # strings: the config goes into TOML and into checkpoints (weights_only loads no Path)
        object.__setattr__(self, "opponent_checkpoints", tuple(str(c) for c in self.opponent_checkpoints))
        rows = self.num_worlds * self.num_learned
        if self.opponents == "pool":
            trained = rows - round(self.opponent_fraction * rows)
            if round(self.opponent_fraction * rows) < 1 or trained < 1:
                raise ValueError(
                    f"config key 'opponent_fraction' = {self.opponent_fraction} gives "
                    f"{rows - trained} opponent rows out of {rows}; need at least one of each"
                )
        else:
            trained = rows
        if trained * self.num_steps_per_env < self.num_mini_batches:
            raise ValueError(
                f"config key 'num_mini_batches' = {self.num_mini_batches} exceeds the "
                f"{trained * self.num_steps_per_env} samples per iteration"
            )

    @classmethod
    def from_dict(cls, values: Mapping[str, object], source: str = "") -> TrainConfig:
        """Build from a mapping (TOML, checkpoint); unknown keys raise ``ValueError``."""
        where = f" in {source}" if source else ""
        names = {f.name: f for f in fields(cls)}
        unknown = sorted(set(values) - set(names))
        if unknown:
            from mazone.scenarios.config import CONFIGS

            every_key = {k for c in CONFIGS.values() for k in c.keys()}  # any scenario's (lanes, routes, ...)
            scenario_keys = sorted(set(unknown) & every_key)
            hint = (
                f" ({scenario_keys} are scenario config keys: put them in the file's [env] table, or pass "
                "--env KEY=VALUE)"
                if scenario_keys
                else ""
            )
            raise ValueError(f"unknown training config key(s) {unknown}{where}{hint}; valid keys: {sorted(names)}")
        kw = {}
        for name, v in values.items():
            default = field_default(names[name])
            if isinstance(default, float) and isinstance(v, int) and not isinstance(v, bool):
                v = float(v)
            if isinstance(default, int) and not isinstance(default, bool) and isinstance(v, float):
                v = int(v) if v.is_integer() else v
            if isinstance(default, tuple) and isinstance(v, list):
                v = tuple(v)
            if isinstance(default, dict) and isinstance(v, dict):
                v = dict(v)
            kw[name] = v
        try:
            return cls(**kw)
        except ValueError as exc:
            raise ValueError(f"{exc}{where}") from None

    def replace(self, **changes: object) -> TrainConfig:
        """A copy with ``changes`` applied (validated)."""
        return type(self).from_dict({**self.to_dict(), **changes})

    def to_dict(self) -> dict[str, object]:
        """Plain-python view (tuples as lists): safe for TOML, JSON, ``weights_only`` loads."""
        out = asdict(self)
        for key, value in out.items():
            if isinstance(value, tuple):
                out[key] = list(value)
        return out

    @property
    def action_type(self) -> str:
        """The scenario ``action_type`` this run trains (``"continuous"`` unless set in ``env``)."""
        return str(self.env.get("action_type", "continuous"))


TRAINING_REWARD = {"progress": 1.0, "arrived": 1.0, "collision": -10.0, "off_road": -10.0, "comfort": -0.02}
"""Reward weights of the default training configs: the engine's ``"default"`` preset with the
collision and off-road weights raised from -2 to -10 (both failures cost the same, so leaving the
road is never a cheaper way out than a crash). With -2, PPO settled on fast driving with frequent
collisions before it found the careful policy; the events, not the reward, are what ``mazone eval``
scores."""


HIGHWAY_META_SPEEDS = (10.0, 15.0, 20.0, 25.0, 30.0)
"""Target speeds [m/s] of the highway default's ``meta`` actions: highway-env's [20, 25, 30] plus
10 and 15. With 20 m/s as the slowest target a car cannot follow a slower one in dense traffic
and must change lanes or crash (the scripted ``meta`` expert too)."""


def default_config(scenario: str) -> TrainConfig:
    """Per-scenario PPO defaults: tuned for intersection and highway on the 2-core reference CPU
    (see docs/training.md); the other scenarios take :class:`TrainConfig`'s field defaults."""
    if scenario not in SCENARIOS:
        raise ValueError(f"scenario must be one of {list(SCENARIOS)}, got {scenario!r}")
    env: dict[str, object] = {"reward": dict(TRAINING_REWARD)}
    if scenario == "highway":
        if "meta" in _engine_action_types():
            env["action_type"] = "meta"
            env["meta_target_speeds"] = list(HIGHWAY_META_SPEEDS)
        return TrainConfig(
            scenario="highway",
            num_worlds=128,
            iterations=10,
            imitation_iterations=40,
            imitation_anchor_updates=50,
            validation_episodes=500,
            encoder_dim=32,
            hidden_dim=64,
            learning_rate=3e-4,
            schedule="fixed",
            env=env,
        )
    if scenario != "intersection":
        return TrainConfig(scenario=scenario, env=env)
    return TrainConfig(
        scenario="intersection",
        num_worlds=1024,
        compile=True,
        num_steps_per_env=8,
        iterations=150,
        obs_normalization=True,
        entropy_coef=0.005,
        imitation_iterations=40,
        imitation_anchor_updates=25,
        num_learning_epochs=1,
        num_mini_batches=2,
        activation="relu",
        init_std=0.1,
        learning_rate=3e-4,
        schedule="fixed",
        env=env,
    )


def _engine_action_types() -> tuple[str, ...]:
    """Action types the installed engine accepts (the highway default prefers ``"meta"``)."""
    from mazone.core.config import ACTION_TYPES

    return tuple(ACTION_TYPES)


def load_toml(path: str | Path) -> dict[str, object]:
    """Read a training TOML file into a mapping; errors name the file."""
    return read_toml(path, "training config file")


def config_to_toml(cfg: TrainConfig) -> str:
    """The config as TOML (readable by ``mazone train --config``)."""
    data = cfg.to_dict()
    env = data.pop("env")
    lines = [f"{key} = {_toml_value(value)}" for key, value in data.items()]
    # TOML has no null: a key set to None (render_mode, the default) is left out, which reads back the same.
    lines += ["", "[env]"] + [f"{key} = {_toml_value(value)}" for key, value in env.items() if value is not None]
    return "\n".join(lines) + "\n"


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(v)}" for k, v in value.items()) + "}"
    raise ValueError(f"cannot write {value!r} as TOML")


def field_default(fld: Field) -> object:
    """The default value of the :class:`TrainConfig` field ``fld``."""
    return fld.default if fld.default is not MISSING else fld.default_factory()


def _check_field(fld: Field, value: object) -> None:
    default = field_default(fld)
    name = fld.name
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ValueError(f"config key '{name}' must be a bool (got {value!r})")
        return
    if isinstance(default, (int, float)):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"config key '{name}' must be a number (got {value!r})")
        if isinstance(default, int) and not float(value).is_integer():
            raise ValueError(f"config key '{name}' must be an integer (got {value!r})")
        if not math.isfinite(float(value)):
            raise ValueError(f"config key '{name}' must be finite (got {value!r})")
    if isinstance(default, str) and not isinstance(value, str):
        raise ValueError(f"config key '{name}' must be a string (got {value!r})")
    if isinstance(default, tuple) and not isinstance(value, tuple):
        raise ValueError(f"config key '{name}' must be a list (got {value!r})")
    rng = fld.metadata.get("range")
    if rng is not None and not (rng[0] <= value <= rng[1]):
        raise ValueError(f"config key '{name}' = {value!r} is out of range; valid range is [{rng[0]}, {rng[1]}]")
    choices = fld.metadata.get("choices")
    if choices is not None and value not in choices:
        raise ValueError(f"config key '{name}' = {value!r} is not valid; choose one of {list(choices)}")
