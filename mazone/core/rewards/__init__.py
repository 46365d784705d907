"""Reward: every named term and preset in one place.

- :mod:`mazone.core.rewards.base`: the five terms the world computes on every step.
- :mod:`mazone.core.rewards.paper_terms`: the seed papers' terms, computed when weighted.
- :mod:`mazone.core.rewards.presets`: the term names, the presets (paper rewards) as weight tables,
  and the weighted sum.
"""
