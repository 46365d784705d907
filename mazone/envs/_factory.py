"""The ``raw_env`` / ``env`` / ``parallel_env`` functions of a versioned env module, as PettingZoo's
own environments define them: ``raw_env`` the AEC env, ``env`` it with PettingZoo's standard
wrappers, ``parallel_env`` the parallel env."""

from __future__ import annotations

from collections.abc import Callable

from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from mazone.envs.aec import DrivingAECEnv
from mazone.envs.driving import DrivingParallelEnv
from mazone.scenarios.registry import get

ParallelFn = Callable[..., DrivingParallelEnv]
"""``parallel_env(num_learned=4, render_mode=None, **config)``."""
RawFn = Callable[..., DrivingAECEnv]
"""``raw_env(num_learned=4, render_mode=None, **config)``."""
EnvFn = Callable[..., OrderEnforcingWrapper]
"""``env(num_learned=4, render_mode=None, **config)``."""


def make_functions(scenario: str) -> tuple[RawFn, EnvFn, ParallelFn]:
    """``(raw_env, env, parallel_env)`` of the registered ``scenario``."""
    summary = get(scenario).summary

    def parallel_env(num_learned: int = 4, render_mode: str | None = None, **config: object) -> DrivingParallelEnv:
        return DrivingParallelEnv(scenario, num_learned=num_learned, render_mode=render_mode, **config)

    def raw_env(num_learned: int = 4, render_mode: str | None = None, **config: object) -> DrivingAECEnv:
        return DrivingAECEnv(parallel_env(num_learned=num_learned, render_mode=render_mode, **config))

    def env(num_learned: int = 4, render_mode: str | None = None, **config: object) -> OrderEnforcingWrapper:
        # mazone's own per-action check (DrivingAECEnv.step) takes the place of PettingZoo's
        # AssertOutOfBounds / ClipOutOfBounds wrappers: it names the agent and the valid range,
        # and an out-of-range continuous action is clipped by the engine with one warning.
        return OrderEnforcingWrapper(raw_env(num_learned=num_learned, render_mode=render_mode, **config))

    parallel_env.__doc__ = f"PettingZoo ParallelEnv of the {scenario} scenario ({summary})."
    raw_env.__doc__ = f"PettingZoo AEC env of the {scenario} scenario, unwrapped (:class:`DrivingAECEnv`)."
    env.__doc__ = f"PettingZoo AEC env of the {scenario} scenario with PettingZoo's standard wrappers."
    return raw_env, env, parallel_env
