"""``roundabout_v0``: learned cars drive through highway-env's roundabout among scripted traffic.

| | |
|---|---|
| Agents | ``learned_<n>`` (a fresh name for every car that enters) |
| Action space | by ``action_type`` (default ``Box(-1, 1, (2,))``, see :mod:`mazone.core.actions`) |
| Observation space | by ``observation`` (default ``Box(-1, 1, (F,))``, see :mod:`mazone.core.observation`) |
| Reward | named terms in ``infos[agent]["reward_terms"]`` (``reward`` preset or weights) |

Arguments: ``num_learned`` (4), ``render_mode`` (None | "rgb_array" | "human") and every key of
:class:`mazone.scenarios.config.RoundaboutConfig` (``routes``: the exits learned cars take,
"right", "straight", "left", "u_turn"; ``traffic_density``, ``max_steps``, ...).

The road is highway-env's ``RoundaboutEnv`` network (ring radius 24 m, 170 m access roads) plus a
short connector at each entry and exit (:mod:`mazone.scenarios.roundabout`). Cars entering the ring
yield to circulating ones; a learned car arrives 25 m into its exit road.

Usage::

    from mazone.envs import roundabout_v0

    env = roundabout_v0.parallel_env(num_learned=4)   # ParallelEnv: dicts of every live agent at once
    aec = roundabout_v0.env(num_learned=4)            # AEC env (one agent a turn), PettingZoo's wrappers on
    raw = roundabout_v0.raw_env(num_learned=4)        # the same AEC env, unwrapped

All three expose ``feature_names``, ``observation_layout``, ``feature_low`` / ``feature_high``,
``action_names`` and ``state()``; ``infos[agent]`` holds ``reward_terms``, ``event``, ``speed``,
``vehicle_id`` and ``neighbor_ids``.

Version history: v0 — first release; ``raw_env`` is the unwrapped AEC env (it was the parallel env).
"""

from mazone.envs._factory import make_functions

raw_env, env, parallel_env = make_functions("roundabout")

__all__ = ["env", "parallel_env", "raw_env"]
