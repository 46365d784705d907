"""mazone: multi-agent driving with a batched torch simulator.

The public entry points are :func:`mazone.vector_env` (batched, torch) and the PettingZoo modules in
:mod:`mazone.envs` (``intersection_v0``, ``highway_v0``).
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__", "vector_env"]


def vector_env(scenario: str, num_worlds: int = 1, device: str = "cpu", **config: object):  # noqa: ANN201
    """Build the batched :class:`mazone.vector.VectorEnv` for ``scenario`` (see its docstring)."""
    from mazone.vector import VectorEnv

    return VectorEnv(scenario, num_worlds=num_worlds, device=device, **config)
