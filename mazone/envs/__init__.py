"""PettingZoo environments: ``intersection_v0``, ``highway_v0``, ``roundabout_v0``, ``merge_v0`` (the
batched engine), ``highway_env_v0`` (highway-env's own envs), :func:`single_agent` (a Gymnasium env)
and :func:`from_config` (any scenario from a TOML file)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mazone.envs.single_agent import single_agent


def from_config(path: str | Path, render_mode: str | None = None, **overrides: Any) -> Any:
    """The PettingZoo ParallelEnv described by the TOML scenario file ``path``.

    The file has a ``scenario = "intersection" | "highway" | "roundabout" | "merge"`` key and config
    keys at the top level or grouped in ``[config]``, ``[traffic]`` (``[traffic.params]``: IDM /
    MOBIL constants), ``[agents]`` and ``[variant]`` tables (see
    :func:`mazone.scenarios.config.load_toml`). ``overrides`` replace keys of the file. Errors name
    the file, the key and the valid values.
    """
    from mazone.envs.driving import DrivingParallelEnv
    from mazone.scenarios.config import load_toml

    _, cfg = load_toml(path)
    if overrides:
        try:
            cfg = cfg.replace(**overrides)
        except ValueError as exc:
            raise ValueError(f"{exc} (overriding {path})") from None
    return DrivingParallelEnv(cfg, num_learned=cfg.num_learned, render_mode=render_mode)


__all__ = ["from_config", "single_agent"]
