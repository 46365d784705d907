"""Checkpoint files written by ``mazone train``: atomic writes and safe, validated reads.

A checkpoint is a ``torch.save`` of a plain dict (tensors, numbers, strings, lists, dicts only), so
it loads with ``torch.load(..., weights_only=True)``: no pickled code is ever executed. Keys:

- ``format`` (``"mazone.policy"``), ``format_version``, ``kind`` (``"training"`` = full training
  state, ``"policy"`` = inference only), ``mazone_version``, ``scenario``;
- ``train_config`` (:meth:`TrainConfig.to_dict`), ``env_config`` (the engine's config as a dict);
- ``spaces``: ``obs_dim``, ``critic_obs_dim`` (rsl-rl critic input width), ``action_type``,
  ``num_actions`` (rsl-rl action width), ``discrete``, ``feature_names``, ``observation_layout``;
- ``rsl_cfg``: the rsl-rl runner config (``actor`` / ``critic`` model configs by ``class_name``);
- ``iteration`` (completed PPO iterations), ``actor_state_dict``;
- training only: ``critic_state_dict``, ``optimizer_state_dict``, ``learning_rate``, ``rng_state``,
  ``env_state``, ``opponent_state``, ``stats_state``, ``history``.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import torch

from mazone.atomic import write_atomic

Checkpoint = dict[str, Any]
"""A checkpoint's entries (the keys above); values are tensors and plain data of many shapes."""

PlainData = str | int | float | bool | None | list["PlainData"] | dict[str, "PlainData"]
"""What a ``weights_only`` load reads back besides tensors."""

FORMAT = "mazone.policy"
FORMAT_VERSION = 1
REQUIRED_KEYS = ("scenario", "spaces", "rsl_cfg", "actor_state_dict", "iteration", "train_config")


ALLOWED_CLASSES = frozenset(
    {
        "mazone.policies.networks:ResidualSetModel",
        "mazone.policies.networks:MLPPolicyModel",
        "mazone.policies.distributions:MaskedCategorical",
        "rsl_rl.modules.distribution:GaussianDistribution",
        "rsl_rl.algorithms:PPO",
    }
)
"""The ``class_name`` values a checkpoint's ``rsl_cfg`` may hold (the ones ``mazone train`` writes).
Loading resolves and calls them, so any other name (``os:system``, ...) is refused: a checkpoint
is data, it must not choose the code that runs."""


def _class_names(value: Any) -> list[Any]:
    """Every ``class_name`` value in a nested config."""
    if isinstance(value, dict):
        found = [value["class_name"]] if "class_name" in value else []
        return found + [n for v in value.values() for n in _class_names(v)]
    if isinstance(value, (list, tuple)):
        return [n for v in value for n in _class_names(v)]
    return []


class CheckpointError(ValueError):
    """A checkpoint file is missing, truncated, not a mazone checkpoint, or for another setup."""


def save_checkpoint(path: str | Path, payload: Checkpoint) -> Path:
    """Write ``payload`` to ``path`` atomically (temp file in the same folder + ``os.replace``).

    A reader never sees a partially written file, and an interrupted write leaves the previous
    file intact.
    """
    return save_atomic(path, {"format": FORMAT, "format_version": FORMAT_VERSION, **payload})


def save_atomic(path: str | Path, data: Any) -> Path:
    """``torch.save(data)`` to ``path`` atomically (:func:`mazone.atomic.write_atomic`)."""
    return write_atomic(path, lambda fh: torch.save(data, fh))


def read_checkpoint(path: str | Path, scenario: str | None = None) -> Checkpoint:
    """Load and validate a checkpoint with ``weights_only=True``.

    Args:
        path: The checkpoint file.
        scenario: If given, the checkpoint must have been trained on this scenario.

    Raises:
        CheckpointError: naming the file and what is wrong with it.

    """
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} is not a file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        raise CheckpointError(
            f"checkpoint {str(path)!r} could not be read safely: it is not a torch file of tensors "
            "and plain data (corrupted, or it holds pickled objects, which are not unpickled: no "
            "code from a checkpoint is ever executed)"
        ) from None
    except Exception as exc:  # noqa: BLE001 - torch's legacy loader fails on foreign bytes with any error (KeyError, IndexError, ...)
        reason = str(exc).splitlines()[0] if str(exc) else "empty file?"
        reason = f"{type(exc).__name__}: {reason}"
        raise CheckpointError(
            f"checkpoint {str(path)!r} could not be read safely (truncated, corrupted, or not a "
            f"torch file written by 'mazone train'): {reason}"
        ) from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {str(path)!r} is not a mazone policy checkpoint (written by 'mazone train')")
    version = data.get("format_version", -1)
    if isinstance(version, bool) or not isinstance(version, int):
        raise CheckpointError(f"checkpoint {str(path)!r} has an invalid format version {version!r}")
    if version > FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {str(path)!r} has format version {data.get('format_version')}; "
            f"this mazone reads versions <= {FORMAT_VERSION}"
        )
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise CheckpointError(f"checkpoint {str(path)!r} lacks the entries {missing}")
    _check_entries(data, path)
    if not isinstance(data["rsl_cfg"], dict):
        raise CheckpointError(f"checkpoint {str(path)!r} has no valid rsl_cfg (the network configuration)")
    foreign = sorted({repr(n) for n in _class_names(data["rsl_cfg"]) if n not in ALLOWED_CLASSES})
    if foreign:
        raise CheckpointError(
            f"checkpoint {str(path)!r} names classes that mazone does not build ({', '.join(foreign)}); "
            f"allowed: {sorted(ALLOWED_CLASSES)}"
        )
    if scenario is not None and data["scenario"] != scenario:
        raise CheckpointError(
            f"checkpoint {str(path)!r} was trained on scenario {data['scenario']!r}, not {scenario!r}"
        )
    return data


SPACE_KEYS = {"obs_dim": int, "critic_obs_dim": int, "num_actions": int, "action_type": str, "discrete": bool}
"""The ``spaces`` entries a policy is rebuilt from, with their types."""


def _check_entries(data: dict[str, Any], path: Path) -> None:
    """``CheckpointError`` naming the file and the entry whose type is wrong (a hand-edited or
    foreign file: the network would fail to build with a message that names neither)."""
    where = f"checkpoint {str(path)!r}"
    if not isinstance(data["scenario"], str):
        raise CheckpointError(f"{where}: entry 'scenario' must be a string (got {data['scenario']!r})")
    if isinstance(data["iteration"], bool) or not isinstance(data["iteration"], int):
        raise CheckpointError(f"{where}: entry 'iteration' must be an integer (got {data['iteration']!r})")
    if not isinstance(data["train_config"], dict):
        kind = type(data["train_config"]).__name__
        raise CheckpointError(f"{where}: entry 'train_config' must be a table (got {kind})")
    spaces = data["spaces"]
    if not isinstance(spaces, dict):
        raise CheckpointError(f"{where}: entry 'spaces' must be a table (got {type(spaces).__name__})")
    for key, kind in SPACE_KEYS.items():
        value = spaces.get(key)
        bad = not isinstance(value, kind) or (kind is int and (isinstance(value, bool) or value < 1))
        if bad:
            rule = "a positive integer" if kind is int else f"a {kind.__name__}"
            raise CheckpointError(f"{where}: entry 'spaces.{key}' must be {rule} (got {value!r})")


def plain_data(value: object) -> PlainData:
    """Nested config value -> str/int/float/bool/None/list/dict (``weights_only`` safe)."""
    if isinstance(value, dict):
        return {str(k): plain_data(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain_data(v) for v in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    item = getattr(value, "item", None)
    if item is not None:
        return item()
    return str(value)
