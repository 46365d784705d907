"""What the modules around the engine see of a world: :class:`WorldView`, a structural type.

Spawns, action adapters, observation sets, KPIs and reward terms are built on one
:class:`mazone.core.world.World` and read (some write) its state. They type it as this protocol
instead of importing the world, which imports them: the dependency points one way, and each
member below is one they use.
"""

from __future__ import annotations

from typing import Protocol

import torch

from mazone.core.config import ScenarioConfig
from mazone.core.control.idm import IDMParams
from mazone.core.control.scripted import Control
from mazone.core.geometry.road import RouteSet
from mazone.core.neighbors import Neighbors
from mazone.core.observation.observer import ObservationSpec, Observer
from mazone.core.scenario import ScenarioDef
from mazone.core.state import VehicleState


class WorldView(Protocol):
    """``W`` worlds of ``V = L + S`` slots (``L`` learned first, then ``S`` scripted) as the engine's
    satellite modules use them. Tensor shapes are per world and slot; units as in
    :class:`mazone.core.state.VehicleState`."""

    cfg: ScenarioConfig
    """The validated scenario config."""
    scenario: ScenarioDef
    """The compiled scenario, on :attr:`device`."""
    routes: RouteSet
    """The scenario's routes (``scenario.routes``)."""
    device: torch.device
    """Where every tensor of the world lives."""
    num_worlds: int
    """``W``."""
    num_learned: int
    """``L``: the learned slots ``[:, :L]``."""
    num_slots: int
    """``V``."""
    dt: float
    """Step length [s]."""
    params: IDMParams
    """The scripted controllers' parameters."""
    state: VehicleState
    """The cars ``[W, V]``."""
    ctl: Control
    """The scripted commands of the next step ``[W, V]``."""
    nb: Neighbors
    """The control neighbour lists ``ctl`` was computed from."""
    must_yield: torch.Tensor
    """``[W, V]`` bool: the right-of-way decision (a car that waits for another)."""
    hit: torch.Tensor
    """``[W, V]`` bool: slots that overlapped another car in the last step."""
    next_vid: torch.Tensor
    """``[W]`` long: each world's next vehicle id."""
    gen: torch.Generator
    """The world's random generator (spawns draw from it)."""
    stats: dict[str, int]
    """Counters of the scripted traffic (spawns, conflicts, collisions, exits, lane changes)."""
    spec: ObservationSpec
    """Names and raw ranges of the engine's observation vector."""
    observer: Observer
    """The engine's vector observer (its neighbour search and static features)."""

    def zero_control(self, mask: torch.Tensor) -> None:
        """Cars just placed in the slots ``mask [W, V]`` coast for their first step and yield to nobody."""
        ...

    def observe(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(obs [W, L, F], raw [W, L, F], critic_extra [W, L, C], neighbor_ids [W, L, K])``."""
        ...

    def observe_joint(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(critic [W, L, F + C], raw [W, L, F], neighbor_ids [W, L, K])``."""
        ...


__all__ = ["WorldView"]
