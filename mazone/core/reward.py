"""Named reward terms and their weights.

Each term is a raw, physically meaningful quantity computed per learned car and step; the reward is
``sum(weights[k] * terms[k])``. Every term is reported in ``infos["reward_terms"]`` (and logged), so a
reward that gets gamed can be seen term by term (the CARLA paper's lesson).

Default terms:

- ``progress``: arc length gained along the route this step / the trip length [-] (a full trip sums
  to about 1).
- ``arrived``: 1 on the step the car reaches its goal.
- ``collision``: 1 on the step the car collides.
- ``off_road``: 1 on the step the car leaves the road.
- ``comfort``: ``(accel / 5)^2 + (jerk / 50)^2`` [-] with accel [m/s^2] and jerk [m/s^3].
"""

from __future__ import annotations

import math
from typing import Any

import torch

TERMS = ("progress", "arrived", "collision", "off_road", "comfort")
"""Names of the reward terms the engine computes."""

PRESETS: dict[str, dict[str, float]] = {
    "default": {"progress": 1.0, "arrived": 1.0, "collision": -2.0, "off_road": -2.0, "comfort": -0.02},
}
"""Preset name -> weights."""


def validate_reward_spec(spec: Any) -> None:
    """Raise ``ValueError`` for an unknown preset, an unknown term or a non-finite weight."""
    if isinstance(spec, str):
        if spec not in PRESETS:
            raise ValueError(
                f"config key 'reward' = {spec!r} is not a preset; choose one of {sorted(PRESETS)} or give a dict of weights"
            )
        return
    if not isinstance(spec, dict):
        raise ValueError(
            f"config key 'reward' must be a preset name or a dict of term -> weight (got {type(spec).__name__})"
        )
    unknown = sorted(set(spec) - set(TERMS))
    if unknown:
        raise ValueError(f"config key 'reward' has unknown term(s) {unknown}; valid terms: {list(TERMS)}")
    for k, w in spec.items():
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not math.isfinite(float(w)):
            raise ValueError(f"config key 'reward': weight of term '{k}' must be a finite number (got {w!r})")


def resolve_weights(spec: Any) -> dict[str, float]:
    """Weights for every term (terms missing from a user dict weigh 0)."""
    validate_reward_spec(spec)
    base = PRESETS[spec] if isinstance(spec, str) else {k: float(v) for k, v in spec.items()}
    return {k: float(base.get(k, 0.0)) for k in TERMS}


def combine(terms: dict[str, torch.Tensor], weights: dict[str, float]) -> torch.Tensor:
    """Weighted sum of the terms."""
    out = torch.zeros_like(next(iter(terms.values())))
    for k, t in terms.items():
        w = weights.get(k, 0.0)
        if w:
            out = out + w * t
    return out
