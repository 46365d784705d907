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

Version history: v0 — first release.
"""

from mazone.envs._factory import make_functions

raw_env, parallel_env, env = make_functions("merge")

__all__ = ["env", "parallel_env", "raw_env"]
