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

Seed-paper terms (:data:`EXTRA_TERMS`, computed by :mod:`mazone.core.rewards.paper_terms` only when their
weight is non-zero; all are >= 0 so that the weight's sign says reward or penalty, as in the
highway paper): see that module for each definition. Presets: ``default``; ``carintersect``
(CarIntersect: +0.5 per checkpoint, +2 at the finish, -1 off track or crash; use ``max_steps=500``);
``acc_paper`` (highway paper Eq. 2); ``maneuver_paper`` (Eq. 3); ``carla_exp1`` .. ``carla_exp5``
(CARLA paper Tables I-V, scaled as documented in :mod:`mazone.core.rewards.paper_terms`).
"""

from __future__ import annotations

import math
from typing import Any

import torch

BASE_TERMS = ("progress", "arrived", "collision", "off_road", "comfort")
"""Terms the world computes on every step (:mod:`mazone.core.rewards.base`)."""
EXTRA_TERMS = (
    "alive",
    "checkpoint",
    "speed_ex",
    "speed_ex_cube",
    "acc_sq",
    "neg_acc_sq",
    "jerk_abs",
    "rss_violation",
    "terminal",
    "maneuver_change",
    "yield_violation",
    "right_lane_available",
    "overtaken_right",
    "overtaking",
    "speed_low_in_lane",
    "speed_high_in_lane",
    "speed_high",
    "closer_small",
    "closer_large",
)
"""Terms of the seed papers' rewards (:mod:`mazone.core.rewards.paper_terms`)."""
TERMS = BASE_TERMS + EXTRA_TERMS
"""Names of every reward term."""

PRESETS: dict[str, dict[str, float]] = {
    "default": {"progress": 1.0, "arrived": 1.0, "collision": -2.0, "off_road": -2.0, "comfort": -0.02},
    "carintersect": {"checkpoint": 0.5, "arrived": 2.0, "off_road": -1.0, "collision": -1.0},
    "acc_paper": {"speed_ex": 0.07, "acc_sq": -0.02, "jerk_abs": -0.0001, "rss_violation": -0.2, "terminal": -10.0},
    "maneuver_paper": {
        "speed_ex_cube": 0.03,
        "neg_acc_sq": -0.0005,
        "maneuver_change": -0.0001,
        "collision": -1.0,
        "right_lane_available": -0.03,
        "overtaken_right": -0.01,
        "overtaking": 0.07,
    },
    "carla_exp1": {"collision": -1000.0, "off_road": -1000.0},
    "carla_exp2": {"collision": -1000.0, "off_road": -1000.0, "alive": 1.0},
    "carla_exp3": {"collision": -1000.0, "off_road": -1000.0, "speed_high": 1.0},
    "carla_exp4": {"collision": -1000.0, "off_road": -1000.0, "speed_low_in_lane": 10.0, "speed_high_in_lane": 20.0},
    "carla_exp5": {
        "collision": -1000.0,
        "off_road": -1000.0,
        "speed_low_in_lane": 10.0,
        "speed_high_in_lane": 20.0,
        "arrived": 500.0,
        "closer_small": 5.0,
        "closer_large": 10.0,
    },
}
"""Preset name -> weights."""


def validate_reward_spec(spec: Any) -> None:
    """Raise ``ValueError`` for an unknown preset, an unknown term or a non-finite weight."""
    if isinstance(spec, str):
        if spec not in PRESETS:
            raise ValueError(
                f"config key 'reward' = {spec!r} is not a preset; choose one of {sorted(PRESETS)} "
                "or give a dict of weights"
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
