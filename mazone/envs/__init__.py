"""PettingZoo environments: ``intersection_v0``, ``highway_v0`` (the batched engine),
``highway_env_v0`` (highway-env's own envs), and :func:`single_agent` (a Gymnasium env)."""

from mazone.envs.single_agent import single_agent

__all__ = ["single_agent"]
