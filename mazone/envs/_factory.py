"""Builds the versioned env modules' ``parallel_env`` / ``env`` / ``raw_env`` functions."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pettingzoo.utils.conversions import parallel_to_aec

from mazone.envs.driving import DrivingParallelEnv

AEC_ATTRIBUTES = (
    "feature_names",
    "observation_layout",
    "feature_low",
    "feature_high",
    "action_names",
    "state_feature_names",
    "world",
)
"""Attributes of the parallel env that the AEC env (``env()``) exposes too."""


def make_functions(scenario: str) -> tuple[Callable[..., Any], Callable[..., Any], Callable[..., Any]]:
    """``(raw_env, parallel_env, env)`` for ``scenario``."""

    def raw_env(num_learned: int = 4, render_mode: str | None = None, **config: Any) -> DrivingParallelEnv:
        return DrivingParallelEnv(scenario, num_learned=num_learned, render_mode=render_mode, **config)

    def parallel_env(num_learned: int = 4, render_mode: str | None = None, **config: Any) -> DrivingParallelEnv:
        return raw_env(num_learned=num_learned, render_mode=render_mode, **config)

    def env(num_learned: int = 4, render_mode: str | None = None, **config: Any) -> Any:
        raw = raw_env(num_learned=num_learned, render_mode=render_mode, **config)
        aec = parallel_to_aec(raw)
        # PettingZoo's parallel_to_aec wrapper does not forward attributes to the parallel env:
        # expose the observation metadata on it (the outer wrappers forward to it).
        inner = aec.env if hasattr(aec, "env") else aec
        for name in AEC_ATTRIBUTES:
            setattr(inner, name, getattr(raw, name))
        # The conversion wrapper collects the actions until every agent has acted; check each one
        # when it is given (else a bad action raises at a later agent's step, naming the wrong
        # call, and stays in the buffer, so every following step raises too).
        buffered_step = inner.step

        def step(action: Any) -> None:
            agent = inner.agent_selection
            done = bool(inner.terminations.get(agent) or inner.truncations.get(agent))
            if done and action is not None:
                raise ValueError(
                    f"{agent} is {'terminated' if inner.terminations.get(agent) else 'truncated'}: "
                    "its step takes the action None (which removes it), got an action"
                )
            if not done:
                if action is None:
                    raise ValueError(f"action of {agent} is None; None is only for a terminated or truncated agent")
                raw.variant.actions.check_single(action, agent)
            buffered_step(action)

        inner.step = step
        return aec

    raw_env.__doc__ = f"The raw ParallelEnv of the {scenario} scenario (see :class:`DrivingParallelEnv`)."
    parallel_env.__doc__ = f"PettingZoo ParallelEnv of the {scenario} scenario."
    env.__doc__ = f"PettingZoo AEC env of the {scenario} scenario (``parallel_to_aec``)."
    return raw_env, parallel_env, env
