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

Version history: v0 — first release.
"""

from mazone.envs._factory import make_functions

raw_env, parallel_env, env = make_functions("highway")

__all__ = ["env", "parallel_env", "raw_env"]
