"""mazone: multi-agent driving with a batched torch simulator.

The public entry points are :func:`mazone.vector_env` (batched, torch) and the PettingZoo modules
``mazone.envs.<scenario>_v0``, one per registered scenario (:mod:`mazone.scenarios.registry`:
``intersection``, ``highway``, ``roundabout``, ``merge``). Importing it registers the single-agent
envs with Gymnasium: ``gymnasium.make("mazone/Intersection-v0")`` (:mod:`mazone.envs.registration`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch

    from mazone.vector import VectorEnv

from mazone.envs.registration import register_envs

__version__ = "0.1.0"

__all__ = ["__version__", "vector_env"]


def vector_env(scenario: str, num_worlds: int = 1, device: str | torch.device = "cpu", **config: object) -> VectorEnv:
    """Build the batched :class:`mazone.vector.VectorEnv` for ``scenario`` (a registered name, a
    ``.toml`` scenario file or a config object; see its docstring)."""
    from mazone.vector import VectorEnv

    return VectorEnv(scenario, num_worlds=num_worlds, device=device, **config)


register_envs()
