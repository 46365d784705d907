"""Every observation set by its ``observation`` name."""

from __future__ import annotations

from typing import TYPE_CHECKING

from mazone.core.observation.bev import BevSet, VectorBevSet
from mazone.core.observation.carintersect import CarIntersectSet
from mazone.core.observation.default import ObservationSet
from mazone.core.observation.highway_paper import HighwayPaperSet

if TYPE_CHECKING:
    from mazone.core.actions.base import ActionAdapter
    from mazone.core.config import ScenarioConfig
    from mazone.core.protocols import WorldView

SETS: dict[str, type[ObservationSet]] = {
    "default": ObservationSet,
    "carintersect": CarIntersectSet,
    "highway_paper": HighwayPaperSet,
    "bev": BevSet,
    "vector+bev": VectorBevSet,
}
"""``observation`` -> observation set class."""


def make_observation_set(cfg: ScenarioConfig, world: WorldView, actions: ActionAdapter | None) -> ObservationSet:
    """The observation set of ``cfg.observation``."""
    if cfg.observation not in SETS:
        raise ValueError(f"observation {cfg.observation!r} is not valid; choose one of {sorted(SETS)}")
    return SETS[cfg.observation](cfg, world, actions)


__all__ = ["SETS", "make_observation_set"]
