"""``intersection_v0``: learned cars cross highway-env's 4-way intersection among scripted traffic.

| | |
|---|---|
| Agents | ``learned_<n>`` (a fresh name for every car that enters) |
| Action space | ``Box(-1, 1, (2,))`` (default): [acceleration, steering] -> [-5, 5] m/s^2, [-pi/4, pi/4] rad |
| Observation space | ``Box(-1, 1, (F,))`` (default): ego, route lookahead, road sensors, K nearest vehicles |
| Reward | named terms in ``infos[agent]["reward_terms"]``: progress, arrived, collision, off_road, comfort |

Arguments: ``num_learned`` (4), ``render_mode`` (None | "rgb_array" | "human") and every key of
:class:`mazone.scenarios.config.IntersectionConfig` (``traffic_density``, ``right_of_way``
("priority_road" | "right_hand"), ``routes``, ``max_steps``, ``dt``, ``respawn``, ...).

Scripted cars follow IDM and the right of way (priority road from highway-env's lane priorities, or
priority to the right as in the CarIntersect paper) and yield to learned cars too.

Usage::

    from mazone.envs import intersection_v0

    env = intersection_v0.parallel_env(num_learned=4)   # ParallelEnv: dicts of every live agent at once
    aec = intersection_v0.env(num_learned=4)            # AEC env (one agent a turn), PettingZoo's wrappers on
    raw = intersection_v0.raw_env(num_learned=4)        # the same AEC env, unwrapped

All three expose ``feature_names``, ``observation_layout``, ``feature_low`` / ``feature_high``,
``action_names`` and ``state()``; ``infos[agent]`` holds ``reward_terms``, ``event``, ``speed``,
``vehicle_id`` and ``neighbor_ids``.

Version history: v0 — first release; ``raw_env`` is the unwrapped AEC env (it was the parallel env).
"""

from mazone.envs._factory import make_functions

raw_env, env, parallel_env = make_functions("intersection")

__all__ = ["env", "parallel_env", "raw_env"]
