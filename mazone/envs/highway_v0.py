"""``highway_v0``: learned cars on a straight multi-lane highway among IDM/MOBIL traffic.

| | |
|---|---|
| Agents | ``learned_<n>`` (a fresh name for every car that enters) |
| Action space | ``Box(-1, 1, (2,))``: [acceleration, steering] (highway-env ``ContinuousAction`` ranges) |
| Observation space | ``Box(-1, 1, (F,))`` (``env.feature_names``, ``env.observation_layout``) |
| Reward | named terms in ``infos[agent]["reward_terms"]``: progress, arrived, collision, off_road, comfort |

Arguments: ``num_learned`` (4), ``render_mode`` and every key of
:class:`mazone.scenarios.config.HighwayConfig` (``lanes`` (3), ``speed_limit`` (30 m/s),
``road_length``, ``trip_length``, ``traffic_density``, ``max_steps``, ``dt``, ``respawn``, ...).
A learned car arrives after ``trip_length`` metres.

Usage::

    from mazone.envs import highway_v0

    env = highway_v0.parallel_env(num_learned=4)   # ParallelEnv: dicts of every live agent at once
    aec = highway_v0.env(num_learned=4)            # AEC env (one agent a turn), PettingZoo's wrappers on
    raw = highway_v0.raw_env(num_learned=4)        # the same AEC env, unwrapped

All three expose ``feature_names``, ``observation_layout``, ``feature_low`` / ``feature_high``,
``action_names`` and ``state()``; ``infos[agent]`` holds ``reward_terms``, ``event``, ``speed``,
``vehicle_id`` and ``neighbor_ids``.

Version history: v0 — first release; ``raw_env`` is the unwrapped AEC env (it was the parallel env).
"""

from mazone.envs._factory import make_functions

raw_env, env, parallel_env = make_functions("highway")

__all__ = ["env", "parallel_env", "raw_env"]
