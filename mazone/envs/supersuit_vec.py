"""SuperSuit's vector env over a mazone PettingZoo env (one row per agent, for SB3 and CleanRL).

SuperSuit 3.11's ``pettingzoo_env_to_vec_env_v1`` gives every name of ``possible_agents`` a fixed
row, so it needs a fixed set of agents: ``respawn=True`` gives every new car a new name and cannot
be converted; :func:`to_supersuit_vec_env` says so instead of SuperSuit's "agent death" assertion.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from mazone.envs.driving import DrivingParallelEnv

if TYPE_CHECKING:
    import gymnasium


def to_supersuit_vec_env(
    env: DrivingParallelEnv, num_vec_envs: int = 1, num_cpus: int = 0, base_class: str = "gymnasium"
) -> gymnasium.vector.VectorEnv:
    """``env`` as SuperSuit's concatenated vector env: ``num_vec_envs`` copies of ``env``, each agent a
    row (a finished agent's row gets zero observations and rewards until the episode ends,
    SuperSuit's ``black_death_v3``); ``num_cpus`` and ``base_class`` as for SuperSuit's
    ``concat_vec_envs_v1`` (``"stable_baselines3"`` for SB3).

    Raises:
        ValueError: ``env`` respawns (``respawn=True``): build it with ``respawn=False``, or use
            :func:`mazone.vector_env`, whose rows respawn in place.
    """
    import supersuit as ss

    parallel = getattr(env, "unwrapped", env)
    if not isinstance(parallel, DrivingParallelEnv):
        raise ValueError(f"env must be a mazone PettingZoo parallel env, got {type(env).__name__}")
    if parallel.config.respawn:
        raise ValueError(
            "SuperSuit's pettingzoo_env_to_vec_env_v1 needs a fixed set of agents, but respawn=True gives "
            "every new car a new agent name: build the env with respawn=False (finished agents' rows are "
            "zero until the episode ends), or use mazone.vector_env, whose rows respawn in place"
        )
    vec = ss.pettingzoo_env_to_vec_env_v1(ss.black_death_v3(env))
    return ss.concat_vec_envs_v1(vec, num_vec_envs, num_cpus=num_cpus, base_class=base_class)
