"""Single-agent Gymnasium view of mazone's scenarios: one learned car among scripted traffic.

For single-agent training scripts (SB3 DQN/PPO, CleanRL, ...)::

    from mazone.envs.single_agent import single_agent

    env = single_agent("intersection", traffic_density=0.5)     # a gymnasium.Env
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

The env is the scenario's PettingZoo env with ``num_learned=1`` and no respawn: the episode ends
when the learned car collides, leaves the road, arrives or times out (``info["event"]`` says
which; ``info["reward_terms"]`` holds the named reward terms). Observation and action spaces are
the PettingZoo env's per-agent spaces.

Scenarios:
    a registered scenario name (``"intersection"``, ``"highway"``, ``"roundabout"``, ``"merge"``):
    mazone's engine (``mazone.envs.<name>_v0``); ``"highway_env:<id>"``: highway-env's own env ``<id>`` (for example
    ``"highway_env:intersection-v1"``) through :mod:`mazone.envs.highway_env_v0`.
"""

from __future__ import annotations

import importlib
from typing import Any

import gymnasium
from pettingzoo import ParallelEnv

from mazone.scenarios.registry import get, scenario_names

__all__ = ["SingleAgentEnv", "single_agent"]

HIGHWAY_ENV_PREFIX = "highway_env:"


class SingleAgentEnv(gymnasium.Env):
    """A ``gymnasium.Env`` over a PettingZoo ParallelEnv that has exactly one agent.

    Args:
        parallel: the PettingZoo env; ``possible_agents`` must hold one name, and the episode
            ends when that agent terminates or is truncated.

    """

    def __init__(self, parallel: ParallelEnv) -> None:
        if len(parallel.possible_agents) != 1:
            raise ValueError(f"parallel must have exactly one possible agent, got {list(parallel.possible_agents)}")
        self.parallel = parallel
        self.agent = parallel.possible_agents[0]
        self.observation_space = parallel.observation_space(self.agent)
        self.action_space = parallel.action_space(self.agent)
        self.render_mode = getattr(parallel, "render_mode", None)
        self.metadata = {
            "render_modes": list(getattr(parallel, "metadata", {}).get("render_modes", [])),
            "render_fps": getattr(parallel, "metadata", {}).get("render_fps", 10),
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict[str, Any]]:
        """Reset the scenario; ``seed`` seeds the PettingZoo env (all its random draws)."""
        super().reset(seed=seed)
        if seed is not None:
            self.action_space.seed(seed)
            self.observation_space.seed(seed)
        obs, infos = self.parallel.reset(seed=seed, options=options)
        return obs[self.agent], infos[self.agent]

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Step the learned car; scripted traffic moves with it."""
        if self.agent not in self.parallel.agents:
            raise RuntimeError("the episode has ended: call reset() before step()")
        obs, rewards, terminations, truncations, infos = self.parallel.step({self.agent: action})
        return (
            obs[self.agent],
            float(rewards[self.agent]),
            bool(terminations[self.agent]),
            bool(truncations[self.agent]),
            infos[self.agent],
        )

    def render(self) -> Any:
        return self.parallel.render()

    def close(self) -> None:
        self.parallel.close()


def single_agent(scenario: str, render_mode: str | None = None, **config: Any) -> SingleAgentEnv:
    """One learned car in ``scenario`` among scripted traffic, as a ``gymnasium.Env``.

    Args:
        scenario: a registered scenario name or ``"highway_env:<highway-env id>"``.
        render_mode: None, ``"rgb_array"`` or ``"human"`` (see :class:`~mazone.envs.driving.DrivingParallelEnv`).
        **config: scenario config keys (``traffic_density``, ``max_steps``, ``reward``, ...), or
            highway-env config keys for ``"highway_env:<id>"``. ``num_learned`` is fixed to 1.

    """
    if "num_learned" in config:
        raise ValueError("single_agent has exactly one learned car: do not pass num_learned")
    if not isinstance(scenario, str):
        raise ValueError(f"scenario must be a string, got {scenario!r}")
    if scenario.startswith(HIGHWAY_ENV_PREFIX):
        from mazone.envs import highway_env_v0

        parallel = highway_env_v0.parallel_env(
            scenario[len(HIGHWAY_ENV_PREFIX) :], num_learned=1, render_mode=render_mode, **config
        )
    elif scenario in scenario_names():
        if config.pop("respawn", False):
            raise ValueError("single_agent ends the episode with its car: respawn must be False")
        module = importlib.import_module(get(scenario).env_module)
        parallel = module.parallel_env(num_learned=1, render_mode=render_mode, respawn=False, **config)
    else:
        raise ValueError(f"scenario must be one of {scenario_names()} or '{HIGHWAY_ENV_PREFIX}<id>', got {scenario!r}")
    return SingleAgentEnv(parallel)
