"""PettingZoo environments: one versioned module ``mazone.envs.<name>_v0`` per registered scenario
(``intersection_v0``, ``highway_v0``, ``roundabout_v0``, ``merge_v0``: the batched engine, see
:mod:`mazone.scenarios.registry`), each with ``parallel_env``, ``env`` (AEC) and ``raw_env`` (AEC,
unwrapped); ``highway_env_v0`` (highway-env's own envs), :func:`single_agent` (a Gymnasium env, also
``gymnasium.make("mazone/Intersection-v0")``), :func:`from_config` (any scenario from a TOML file) and
:func:`to_supersuit_vec_env` (SuperSuit's vector env, ``respawn=False`` only)."""

from __future__ import annotations

import importlib
from pathlib import Path
from types import ModuleType

from mazone.envs.driving import DrivingParallelEnv
from mazone.envs.single_agent import single_agent
from mazone.envs.supersuit_vec import to_supersuit_vec_env
from mazone.scenarios.registry import get


def scenario_module(scenario: str) -> ModuleType:
    """The versioned env module of the registered ``scenario`` (``ValueError`` naming the choices
    for an unknown name)."""
    return importlib.import_module(get(scenario).env_module)


def from_config(path: str | Path, render_mode: str | None = None, **overrides: object) -> DrivingParallelEnv:
    """The PettingZoo ParallelEnv described by the TOML scenario file ``path``.

    The file has a ``scenario = "<registered name>"`` key and config keys at the top level or
    grouped in ``[config]``, ``[traffic]`` (``[traffic.params]``: IDM / MOBIL constants),
    ``[agents]`` and ``[variant]`` tables (see :func:`mazone.scenarios.config.load_toml`).
    ``overrides`` replace keys of the file. Errors name the file, the key and the valid values.
    """
    from mazone.scenarios.config import load_toml

    _, cfg = load_toml(path)
    if overrides:
        try:
            cfg = cfg.replace(**overrides)
        except ValueError as exc:
            raise ValueError(f"{exc} (overriding {path})") from None
    return DrivingParallelEnv(cfg, num_learned=cfg.num_learned, render_mode=render_mode)


__all__ = ["from_config", "scenario_module", "single_agent", "to_supersuit_vec_env"]
