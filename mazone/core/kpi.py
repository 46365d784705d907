"""Behaviour KPIs of every learned car over its episode (the CARLA paper's lesson: a reward can be
gamed by standing still or circling; these numbers show it), batched over ``[W, L]`` slots.

Per car, from its entry to its last step:

- ``mean_speed`` [m/s]; ``stationary_fraction``: share of steps with ``|v| <`` :data:`STATIONARY_SPEED`.
- ``path_efficiency``: route progress / distance driven [-] (1 on the route, about 0 when circling;
  0 when it drove less than :data:`MIN_DISTANCE`).
- ``mean_abs_yaw_rate`` [rad/s]; ``lane_keeping_error``: mean ``|lateral offset|`` [m];
  ``mean_abs_jerk`` (comfort) [m/s^3]; ``distance`` driven [m]; ``steps``.
- Flags: ``standing_still`` when ``stationary_fraction >=`` :data:`STANDING_FRACTION`;
  ``circling`` when ``mean_abs_yaw_rate >=`` :data:`CIRCLING_YAW_RATE`, ``path_efficiency <``
  :data:`CIRCLING_EFFICIENCY` and ``distance >=`` :data:`MIN_DISTANCE`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import torch

from mazone.core.geometry.road import wrap_to_pi

if TYPE_CHECKING:
    from mazone.core.protocols import WorldView

STATIONARY_SPEED = 0.5
"""Speed below which a car counts as stationary [m/s]."""
STANDING_FRACTION = 0.5
"""``standing_still`` flag: at least this share of the episode stationary [-]."""
CIRCLING_YAW_RATE = 0.3
"""``circling`` flag: mean |yaw rate| at least this [rad/s] (a 90 degree turn over 5 s is 0.31)."""
CIRCLING_EFFICIENCY = 0.5
"""``circling`` flag: path efficiency below this [-]."""
MIN_DISTANCE = 10.0
"""Below this distance driven [m] path efficiency is 0 and ``circling`` is not flagged."""

KPI_NAMES = (
    "mean_speed",
    "stationary_fraction",
    "path_efficiency",
    "mean_abs_yaw_rate",
    "lane_keeping_error",
    "mean_abs_jerk",
    "distance",
    "steps",
)
FLAG_NAMES = ("standing_still", "circling")


class KpiTracker:
    """Running sums per learned slot; reset whenever a new car enters the slot."""

    state_fields: ClassVar[tuple[str, ...]] = ("vid", "sums")
    """The tracker's state (:mod:`mazone.core.snapshot`)."""

    def __init__(self, world: WorldView) -> None:
        self.world = world
        self.n_l = world.num_learned
        shape = (world.num_worlds, world.num_learned)
        dev = world.device
        self.vid = torch.full(shape, -2, dtype=torch.long, device=dev)
        self.sums = torch.zeros(6, *shape, device=dev)
        """Sums of speed, stationary, |yaw rate|, |lateral|, |jerk| and the step count."""

    def reset(self) -> None:
        self.vid.fill_(-2)
        self.sync()

    def sync(self, dense: bool = False) -> None:
        """Start the sums afresh in the slots whose car changed. ``dense``: without the
        data-dependent early exit (inside the compiled core; the same result)."""
        vid = self.world.state.vid[:, : self.n_l]
        new = vid != self.vid
        if dense or bool(new.any()):
            self.vid.copy_(vid)
            self.sums.masked_fill_(new.unsqueeze(0), 0.0)

    def update(self, heading_before: torch.Tensor, alive_before: torch.Tensor) -> None:
        """Add the step just taken (``heading_before``, ``alive_before``: ``[W, L]`` before it)."""
        st, n_l, dt = self.world.state, self.n_l, self.world.dt
        v = st.speed[:, :n_l]
        yaw = wrap_to_pi(st.heading[:, :n_l] - heading_before).abs() / dt
        jerk = ((st.accel[:, :n_l] - st.prev_accel[:, :n_l]) / dt).abs()
        step = torch.stack(
            [v, (v.abs() < STATIONARY_SPEED).float(), yaw, st.lateral[:, :n_l].abs(), jerk, torch.ones_like(v)]
        )
        self.sums.add_(torch.where(alive_before.unsqueeze(0), step, 0.0))

    def step(self, heading_before: torch.Tensor, alive_before: torch.Tensor) -> dict[str, torch.Tensor]:
        """:meth:`update` then :meth:`values` (one kernel with the engine's ``compile``)."""
        self.update(heading_before, alive_before)
        return self.values()

    def values(self) -> dict[str, torch.Tensor]:
        """KPIs ``[W, L]`` of the cars now (or just finished) in each slot, flags as bool tensors."""
        st, n_l = self.world.state, self.n_l
        n = self.sums[5].clamp(min=1.0)
        dist = st.odometer[:, :n_l]
        progress = st.s[:, :n_l] - st.start_s[:, :n_l]
        eff = torch.where(dist >= MIN_DISTANCE, progress / dist.clamp(min=1e-6), 0.0)
        out = {
            "mean_speed": self.sums[0] / n,
            "stationary_fraction": self.sums[1] / n,
            "path_efficiency": eff,
            "mean_abs_yaw_rate": self.sums[2] / n,
            "lane_keeping_error": self.sums[3] / n,
            "mean_abs_jerk": self.sums[4] / n,
            "distance": dist.clone(),
            "steps": self.sums[5].clone(),
        }
        out["standing_still"] = out["stationary_fraction"] >= STANDING_FRACTION
        out["circling"] = (
            (out["mean_abs_yaw_rate"] >= CIRCLING_YAW_RATE) & (eff < CIRCLING_EFFICIENCY) & (dist >= MIN_DISTANCE)
        )
        return out


__all__ = ["FLAG_NAMES", "KPI_NAMES", "KpiTracker"]
