"""The pair-operations interface: the engine's loops over every car's ``K`` control neighbours.

The path leader, the right of way, the emergency brake and the collision test look at the pairs
``(i, j)`` of a car ``i`` and one of its neighbours ``j`` (:class:`mazone.core.neighbors.Neighbors`
in the ``[K, W, V]`` layout). The controllers compute the per-car quantities; a :class:`PairOps`
computes the pair part. Every implementation makes the decisions of the reference
(:class:`mazone.accel.reference.ReferencePairOps`) bit for bit.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import torch

from mazone.core.geometry.conflicts import ConflictTable
from mazone.core.geometry.road import RouteSet
from mazone.core.neighbors import Neighbors
from mazone.core.state import VehicleState


@dataclass
class YieldCars:
    """Per-car inputs ``[W, V]`` of the right-of-way pair test.

    Attributes:
        route: route index; s: arc length [m]; half: half length [m]; wait: waiting time [s];
        vid: vehicle id (older ids first between cars that waited as long).
        v_go: speed [m/s] at which the car would cross now; v_fast / v_slow: the fastest speed at
            which it may arrive and the slowest at which it may leave a conflict zone [m/s].
        d_front: distance to the path leader [m] (a car queued behind a nearer leader is not first).
        waiting: bool, it stands at its stop line; committed: bool, it is past its line or pulling
            away from it; can_stop: bool, it can still stop before its line.
    """

    route: torch.Tensor
    s: torch.Tensor
    half: torch.Tensor
    v_go: torch.Tensor
    v_fast: torch.Tensor
    v_slow: torch.Tensor
    d_front: torch.Tensor
    wait: torch.Tensor
    vid: torch.Tensor
    waiting: torch.Tensor
    committed: torch.Tensor
    can_stop: torch.Tensor


@dataclass
class BrakeCars:
    """Per-car inputs ``[W, V]`` of the emergency-brake pair test.

    Attributes:
        x, y: position [m]; c, s: cosine and sine of the heading; speed: [m/s];
        v_self: the speed [m/s] the car itself is predicted at (at least a crawl);
        width: [m]; radius: bounding radius [m]; half_l, half_w: half length and width [m];
        route: route index; yielding: bool, the car holds at its stop line (crossing cars that
            yield are trusted to stay out of the zone).
    """

    x: torch.Tensor
    y: torch.Tensor
    c: torch.Tensor
    s: torch.Tensor
    speed: torch.Tensor
    v_self: torch.Tensor
    width: torch.Tensor
    radius: torch.Tensor
    half_l: torch.Tensor
    half_w: torch.Tensor
    route: torch.Tensor
    yielding: torch.Tensor


@dataclass
class CarBoxes:
    """Per-car oriented boxes ``[W, V]`` of the collision test.

    Attributes:
        x, y: centre [m]; heading: [rad]; length, width: [m].
    """

    x: torch.Tensor
    y: torch.Tensor
    heading: torch.Tensor
    length: torch.Tensor
    width: torch.Tensor


def check_pairs(idx: torch.Tensor, valid: torch.Tensor, k_first: bool, per_car: torch.Tensor) -> None:
    """Raise ValueError unless ``idx`` and ``valid`` are the same pair layout (``[K, W, V]``, or
    ``[W, V, K]`` without ``k_first``) over the per-car ``[W, V]`` shape of ``per_car`` (a native
    kernel would read past its buffers otherwise)."""
    rows = idx.shape[1:] if k_first else idx.shape[:2]
    if idx.dim() != 3 or valid.shape != idx.shape or rows != per_car.shape:
        raise ValueError(
            f"pairs must be {'[K, W, V]' if k_first else '[W, V, K]'} over the cars' [W, V]: idx "
            f"{tuple(idx.shape)}, valid {tuple(valid.shape)}, cars {tuple(per_car.shape)}"
        )


class PairOps(ABC):
    """The pair part of the controllers and of the collision test, over ``nb``'s pairs
    (``[K, W, V]`` layout). Outputs are ``[W, V]``.

    Each operation is documented here once, and checks its arguments here (:func:`check_pairs`);
    an implementation provides the underscored method of the same name on checked arguments."""

    def path_leader(self, st: VehicleState, routes: RouteSet, nb: Neighbors) -> tuple[torch.Tensor, torch.Tensor]:
        """``(d_front, k_front)``: the nearest neighbour ahead along each car's own route, its
        centre distance [m] (``INF``: none) and its neighbour rank (the first of equal ones)."""
        check_pairs(nb.idx, nb.valid, nb.k_first, st.s)
        return self._path_leader(st, routes, nb)

    def yield_pairs(
        self, nb: Neighbors, cars: YieldCars, conf: ConflictTable, gap_margin: float, yield_horizon: float
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(yields, zone)``: bool, the car must give way to one of its neighbours (before the
        caller's "still deciding" mask), and the entry [m] of the nearest conflict zone a
        neighbour occupies that the car has not reached (``INF``: none)."""
        check_pairs(nb.idx, nb.valid, nb.k_first, cars.s)
        return self._yield_pairs(nb, cars, conf, gap_margin, yield_horizon)

    def yield_pairs_with_leaders(
        self,
        nb: Neighbors,
        cars: YieldCars,
        conf: ConflictTable,
        gap_margin: float,
        yield_horizon: float,
        may_follow: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """:meth:`yield_pairs` and, for the cars ``may_follow`` (bool: no stop line, deciding),
        the car they yield to as a leader: ``(yields, zone, d_lead, j_lead)``, its centre distance
        along the car's route [m] (mapped through the zone's entries; ``INF``: none) and slot."""
        check_pairs(nb.idx, nb.valid, nb.k_first, cars.s)
        return self._yield_pairs_with_leaders(nb, cars, conf, gap_margin, yield_horizon, may_follow)

    def brake_pairs(
        self, nb: Neighbors, cars: BrakeCars, conflicts: torch.Tensor | None, margin: float, horizon: float
    ) -> torch.Tensor:
        """bool: a neighbour ahead comes closer than the half widths plus ``margin`` [m] within
        ``horizon`` [s] at constant velocities, or (with ``conflicts``, the ``[R, R]`` table of
        conflicting routes) a crossing neighbour's box comes within ``margin`` of the car's."""
        check_pairs(nb.idx, nb.valid, nb.k_first, cars.x)
        return self._brake_pairs(nb, cars, conflicts, margin, horizon)

    def collisions(
        self,
        x: torch.Tensor,
        y: torch.Tensor,
        heading: torch.Tensor,
        length: torch.Tensor,
        width: torch.Tensor,
        idx: torch.Tensor,
        valid: torch.Tensor,
    ) -> torch.Tensor:
        """bool: the car's box (``x``, ``y`` [m], ``heading`` [rad], ``length``, ``width`` [m], all
        ``[W, V]``) overlaps the box of one of its ``valid`` neighbours ``idx`` (``[K, W, V]``), or
        it is a neighbour whose box such a car overlaps."""
        check_pairs(idx, valid, True, x)
        return self._collisions(CarBoxes(x, y, heading, length, width), idx, valid)

    @abstractmethod
    def _path_leader(self, st: VehicleState, routes: RouteSet, nb: Neighbors) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`path_leader` on checked arguments."""

    @abstractmethod
    def _yield_pairs(
        self, nb: Neighbors, cars: YieldCars, conf: ConflictTable, gap_margin: float, yield_horizon: float
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`yield_pairs` on checked arguments."""

    @abstractmethod
    def _yield_pairs_with_leaders(
        self,
        nb: Neighbors,
        cars: YieldCars,
        conf: ConflictTable,
        gap_margin: float,
        yield_horizon: float,
        may_follow: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """:meth:`yield_pairs_with_leaders` on checked arguments."""

    @abstractmethod
    def _brake_pairs(
        self, nb: Neighbors, cars: BrakeCars, conflicts: torch.Tensor | None, margin: float, horizon: float
    ) -> torch.Tensor:
        """:meth:`brake_pairs` on checked arguments."""

    @abstractmethod
    def _collisions(self, boxes: CarBoxes, idx: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """:meth:`collisions` on checked arguments (``idx`` and ``valid`` ``[K, W, V]``)."""
