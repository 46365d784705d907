"""Reference side of ``mazone bench``: highway-env's own intersection, timed through mazone.

highway-env simulates every car as a Python object (15 Hz physics, 1 Hz decisions by default in
``intersection-v1``); :func:`measure_highway_env` runs it with several controlled cars and random
continuous actions so ``mazone bench`` can put mazone's batched engine beside it in the same units.
"""

from __future__ import annotations

import time
from typing import Any

import highway_env
import numpy as np

from mazone.envs import highway_env_v0

__all__ = ["measure_highway_env"]

REFERENCE_ENV_ID = "intersection-v1"
"""The highway-env id timed: the continuous-action four-way intersection."""


def measure_highway_env(num_agents: int = 4, steps: int = 30, seed: int = 0, **highway_config: Any) -> dict[str, Any]:
    """Time ``steps`` policy steps of highway-env's ``intersection-v1`` with ``num_agents`` cars.

    Every live agent takes a uniform random action in ``[-1, 1]^2`` (acceleration, steering);
    when all agents have finished the episode is reset with the next seed, and the reset is
    counted in the wall time (as it would be in a training loop); building the env and its first
    reset are not.

    Args:
        num_agents: controlled cars, 1..4 (the layout has one approach lane per arm).
        steps: policy steps to time (>= 1).
        seed: seed of the first episode and of the action draws.
        **highway_config: highway-env config overrides (for example ``duration`` [s]).

    Returns:
        ``agent_steps_per_s`` (agent decisions per wall second), ``sim_agent_seconds_per_wall_s``
        (agent steps x policy period [s] / wall seconds), ``env_steps_per_s``, ``wall_s`` (all
        steps and resets), ``step_wall_s`` (inside ``step`` only), ``steps``, ``agent_steps``,
        ``episodes`` (started), ``policy_period_s`` and ``config`` (what was timed).

    """
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be an int >= 1, got {steps!r}")
    if not isinstance(num_agents, int) or not 1 <= num_agents <= 4:
        raise ValueError(f"num_agents must be an int in [1, 4], got {num_agents!r}")
    rng = np.random.default_rng(seed)
    env = highway_env_v0.parallel_env(REFERENCE_ENV_ID, num_learned=num_agents, **highway_config)
    env.reset(seed=seed)
    start = time.perf_counter()
    episodes, agent_steps, step_wall = 1, 0, 0.0
    for _ in range(steps):
        if not env.agents:
            env.reset(seed=seed + episodes)
            episodes += 1
        actions = {a: rng.uniform(-1.0, 1.0, 2).astype(np.float32) for a in env.agents}
        tick = time.perf_counter()
        env.step(actions)
        step_wall += time.perf_counter() - tick
        agent_steps += len(actions)
    wall = time.perf_counter() - start
    config = env.highway.config
    env.close()
    return {
        "agent_steps_per_s": agent_steps / wall,
        "sim_agent_seconds_per_wall_s": agent_steps * env.dt / wall,
        "env_steps_per_s": steps / wall,
        "wall_s": wall,
        "step_wall_s": step_wall,
        "steps": steps,
        "agent_steps": agent_steps,
        "episodes": episodes,
        "policy_period_s": env.dt,
        "config": {
            "env_id": REFERENCE_ENV_ID,
            "highway_env_version": highway_env.__version__,
            "num_agents": num_agents,
            "seed": seed,
            "action": "uniform random continuous [-1, 1]^2",
            "simulation_frequency_hz": config["simulation_frequency"],
            "policy_frequency_hz": config["policy_frequency"],
            "duration_s": config["duration"],
            "initial_vehicle_count": config["initial_vehicle_count"],
            "spawn_probability": config["spawn_probability"],
        },
    }
