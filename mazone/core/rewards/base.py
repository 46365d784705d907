"""The five reward terms the world computes for the learned slots on every step (see
:mod:`mazone.core.rewards.presets` for their definitions)."""

from __future__ import annotations

import torch

from mazone.core.outcome import LearnedOutcome
from mazone.core.state import VehicleState

COMFORT_ACCEL = 5.0
"""Acceleration [m/s^2] that costs 1 in the ``comfort`` term (the continuous action's full scale)."""
COMFORT_JERK = 50.0
"""Jerk [m/s^3] that costs 1 in the ``comfort`` term."""
MIN_TRIP = 1.0
"""Shortest trip [m] the ``progress`` term divides by (a car spawned at its goal)."""


def base_terms(
    st: VehicleState, num_learned: int, s_before: torch.Tensor, out: LearnedOutcome, dt: float
) -> dict[str, torch.Tensor]:
    """``progress``, ``arrived``, ``collision``, ``off_road`` and ``comfort`` ``[W, L]`` of the step of
    ``dt`` [s] just taken (``s_before [W, L]``: the arc lengths [m] before it; ``out``: its events)."""
    sl = slice(0, num_learned)
    alive_l = st.alive[:, sl]
    trip = (st.goal_s[:, sl] - st.start_s[:, sl]).clamp(min=MIN_TRIP)
    jerk = (st.accel[:, sl] - st.prev_accel[:, sl]) / dt
    return {
        "progress": torch.where(alive_l, (st.s[:, sl] - s_before) / trip, 0.0),
        "arrived": out.arrived.float(),
        "collision": out.collided.float(),
        "off_road": out.off_road.float(),
        "comfort": torch.where(alive_l, (st.accel[:, sl] / COMFORT_ACCEL) ** 2 + (jerk / COMFORT_JERK) ** 2, 0.0),
    }


__all__ = ["COMFORT_ACCEL", "COMFORT_JERK", "MIN_TRIP", "base_terms"]
