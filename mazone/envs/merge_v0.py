"""``merge_v0``: learned cars on highway-env's merge: a two-lane highway and an on-ramp from the right.

| | |
|---|---|
| Agents | ``learned_<n>`` (a fresh name for every car that enters) |
| Action space | by ``action_type`` (default ``Box(-1, 1, (2,))``, see :mod:`mazone.core.actions`) |
| Observation space | by ``observation`` (default ``Box(-1, 1, (F,))``, see :mod:`mazone.core.observation`) |
| Reward | named terms in ``infos[agent]["reward_terms"]`` (``reward`` preset or weights) |

Arguments: ``num_learned`` (4), ``render_mode`` (None | "rgb_array" | "human") and every key of
:class:`mazone.scenarios.config.MergeConfig` (``speed_limit`` (30 m/s), ``traffic_density``,
``max_steps``, ...).

The road is highway-env's ``MergeEnv`` network plus a merge lane from the ramp's end into the right
lane (:mod:`mazone.scenarios.merge`). Ramp cars yield to right-lane traffic at the start of the merge
section; highway cars change lanes by MOBIL. A learned car arrives 20 m before the road's end.

Usage::

    from mazone.envs import merge_v0

    env = merge_v0.parallel_env(num_learned=4)   # ParallelEnv: dicts of every live agent at once
    aec = merge_v0.env(num_learned=4)            # AEC env (one agent a turn), PettingZoo's wrappers on
    raw = merge_v0.raw_env(num_learned=4)        # the same AEC env, unwrapped

All three expose ``feature_names``, ``observation_layout``, ``feature_low`` / ``feature_high``,
``action_names`` and ``state()``; ``infos[agent]`` holds ``reward_terms``, ``event``, ``speed``,
``vehicle_id`` and ``neighbor_ids``.

Version history: v0 — first release; ``raw_env`` is the unwrapped AEC env (it was the parallel env).
"""

from mazone.envs._factory import make_functions

raw_env, env, parallel_env = make_functions("merge")

__all__ = ["env", "parallel_env", "raw_env"]
