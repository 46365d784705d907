"""How a step ends for each car: a learned car's event (collision, off road, arrival, timeout) and
the scripted cars that leave the road (crashed, or past their route's end)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import torch

from mazone.core.geometry.road import RouteSet
from mazone.core.state import VehicleState

EVENT_NONE, EVENT_COLLISION, EVENT_OFF_ROAD, EVENT_ARRIVED, EVENT_TIMEOUT = range(5)
EVENT_NAMES = ("none", "collision", "off_road", "arrived", "timeout")
"""Event codes of a learned car's step (index = code)."""

QUICK_EXIT_S = 60.0
"""A scripted car that leaves its route within this time of entering [s] counts in
``stats["scripted_exited_60s"]`` (traffic that flows)."""


class LearnedOutcome(NamedTuple):
    """The events of the learned slots' step, ``[W, L]`` each (exclusive, in priority order:
    collision, off road, arrival; a timeout only without one of them)."""

    collided: torch.Tensor
    off_road: torch.Tensor
    arrived: torch.Tensor
    terminated: torch.Tensor
    truncated: torch.Tensor
    event: torch.Tensor
    """Event code (:data:`EVENT_NAMES`)."""


def learned_outcome(
    st: VehicleState, num_learned: int, hit: torch.Tensor, off_road_lateral: float, max_steps: int
) -> LearnedOutcome:
    """The events of the learned slots after a step: ``hit [W, V]`` the slots that overlapped
    another car; off road beyond ``off_road_lateral`` [m] from the route; arrived at ``goal_s``;
    truncated after ``max_steps`` steps."""
    sl = slice(0, num_learned)
    alive_l = st.alive[:, sl]
    collided = hit[:, sl] & alive_l
    off_road = (st.lateral[:, sl].abs() > off_road_lateral) & alive_l & ~collided
    arrived = (st.s[:, sl] >= st.goal_s[:, sl]) & alive_l & ~collided & ~off_road
    terminated = collided | off_road | arrived
    truncated = (st.age[:, sl] >= max_steps) & alive_l & ~terminated
    event = torch.zeros_like(st.vid[:, sl])
    event = torch.where(truncated, EVENT_TIMEOUT, event)
    event = torch.where(arrived, EVENT_ARRIVED, event)
    event = torch.where(off_road, EVENT_OFF_ROAD, event)
    event = torch.where(collided, EVENT_COLLISION, event)
    return LearnedOutcome(collided, off_road, arrived, terminated, truncated, event)


def scripted_leaving(
    st: VehicleState, routes: RouteSet, hit: torch.Tensor, dt: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(leaving [W, V], counts [3])``: the scripted cars that leave the road after a step (crashed,
    or past their route's ``end_s``), and the step's counts of scripted collisions (those without a
    learned car in the same world's crash), exits and exits within :data:`QUICK_EXIT_S` of
    entering (steps of ``dt`` [s])."""
    scripted = st.alive & ~st.learned
    crash_s = hit & scripted
    exit_s = scripted & (st.s >= routes.end_s[st.route])
    counts = torch.stack(
        [
            (hit & scripted & ~(hit & st.learned).any(1, keepdim=True)).sum(),
            exit_s.sum(),
            (exit_s & (st.age.float() * dt <= QUICK_EXIT_S)).sum(),
        ]
    )
    return crash_s | exit_s, counts


@dataclass
class StepResult:
    """What one world step reports for the learned slots, ``[W, L]`` tensors."""

    event: torch.Tensor
    terms: dict[str, torch.Tensor]
    reward: torch.Tensor
    terminated: torch.Tensor
    truncated: torch.Tensor
    episode_length: torch.Tensor
    vid: torch.Tensor
    speed: torch.Tensor
    kpis: dict[str, torch.Tensor] = field(default_factory=dict)
    """The KPIs ``[W, L]`` of the cars of this step (:class:`mazone.core.kpi.KpiTracker`), when
    :meth:`mazone.core.world.World.step` was given a tracker; else empty."""


__all__ = [
    "EVENT_ARRIVED",
    "EVENT_COLLISION",
    "EVENT_NAMES",
    "EVENT_NONE",
    "EVENT_OFF_ROAD",
    "EVENT_TIMEOUT",
    "LearnedOutcome",
    "StepResult",
    "learned_outcome",
    "scripted_leaving",
]
