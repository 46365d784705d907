"""Gymnasium ids of the single-agent envs: ``gymnasium.make("mazone/Intersection-v0")`` for every
registered scenario (``mazone/Highway-v0``, ``mazone/Roundabout-v0``, ``mazone/Merge-v0``), the
env of :func:`mazone.envs.single_agent.single_agent` (its keyword arguments go through ``make``).
Registered by ``import mazone`` (``gymnasium.make("mazone:mazone/Intersection-v0")`` imports it)."""

from __future__ import annotations

import gymnasium

from mazone.scenarios.registry import scenario_names

NAMESPACE = "mazone"
"""Gymnasium namespace of mazone's env ids."""


def gym_id(scenario: str) -> str:
    """The Gymnasium id of the registered ``scenario`` (``"mazone/Intersection-v0"``)."""
    return f"{NAMESPACE}/{scenario.title()}-v0"


def register_envs() -> None:
    """Register :func:`gym_id` of every registered scenario with Gymnasium (once)."""
    for scenario in scenario_names():
        env_id = gym_id(scenario)
        if env_id not in gymnasium.registry:
            gymnasium.register(
                env_id, entry_point="mazone.envs.single_agent:single_agent", kwargs={"scenario": scenario}
            )


__all__ = ["NAMESPACE", "gym_id", "register_envs"]
