"""The scripted driver: one batched controller composed of path following, IDM, right of way,
emergency braking and lane keeping, for every slot of every world (learned slots included: their
commands are the scripted baseline)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from mazone.accel.base import PairOps
from mazone.core.control.emergency import emergency_brake
from mazone.core.control.idm import IDMParams, longitudinal
from mazone.core.control.right_of_way import right_of_way
from mazone.core.control.steering import steering_control
from mazone.core.geometry.conflicts import ConflictTable
from mazone.core.geometry.road import RouteSet
from mazone.core.neighbors import Neighbors, Smallest, find_neighbors, pick
from mazone.core.state import VehicleState
from mazone.core.tensor_ops import INF


@dataclass
class Control:
    """Scripted controls for every slot and what the right-of-way logic decided."""

    accel: torch.Tensor
    """``[W, V]`` acceleration command [m/s^2]."""
    steer: torch.Tensor
    """``[W, V]`` front-wheel angle [rad]."""
    must_yield: torch.Tensor
    """``[W, V]`` bool: the car holds at its stop line for a car with right of way."""


class ScriptedController:
    """The scripted commands of every slot in a state.

    Args:
        routes: the route set; conflicts: its conflict zones (``None``: no crossing traffic).
        num_neighbors: ``K``, the control neighbours per car.
        ops: the pair operations (:func:`mazone.accel.select_pair_ops`).
        select: the k-smallest selection of the neighbour search
            (:func:`mazone.core.neighbors.smallest_for`).
    """

    def __init__(
        self,
        routes: RouteSet,
        conflicts: ConflictTable | None,
        num_neighbors: int,
        ops: PairOps,
        select: Smallest,
    ) -> None:
        self.routes = routes
        self.conflicts = conflicts
        self.num_neighbors = num_neighbors
        self.ops = ops
        self.select = select
        # Routes without a stop line in a world with conflict zones (a merge's through lane): a car
        # there that must yield follows the car it yields to.
        self.follow_yields = conflicts is not None and bool(torch.isinf(routes.stop_s).any())

    def __call__(
        self, st: VehicleState, prev_yield: torch.Tensor, p: IDMParams, dt: float
    ) -> tuple[Control, Neighbors]:
        """The commands in state ``st`` (``prev_yield``: the last step's right-of-way decision;
        ``dt`` [s]: the step, over which a car brakes at most to a standstill) and the neighbour
        lists they were computed from (``[K, W, V]``)."""
        routes, conf, ops = self.routes, self.conflicts, self.ops
        nb = find_neighbors(st, self.num_neighbors, k_first=True, select=self.select)
        d_front, k_front = ops.path_leader(st, routes, nb)
        j_front = pick(nb, k_front)
        if conf is None:
            must_yield = torch.zeros_like(st.alive)
            hold = torch.full_like(st.s, INF)
        elif self.follow_yields:
            must_yield, hold, (d_lead, j_lead) = right_of_way(
                st, routes, conf, p, nb, d_front, prev_yield, ops, follow=True
            )
            # A car without a stop line that yields follows the car it yields to.
            nearer = d_lead < d_front
            d_front = torch.where(nearer, d_lead, d_front)
            j_front = torch.where(nearer, j_lead, j_front)
        else:
            must_yield, hold = right_of_way(st, routes, conf, p, nb, d_front, prev_yield, ops)
        accel = longitudinal(st, routes, p, d_front, j_front, hold)
        # Crossing cars that must yield are trusted to hold at their line, learned ones too: for a
        # learned car entering out of turn the scripted cars keep only the centre check (braking
        # harder for it would make barging in pay in training).
        emergency = emergency_brake(st, p, nb, ops, conf, must_yield)
        accel = torch.where(emergency, -p.brake_max, accel)
        accel = accel.clamp(-p.brake_max, p.acc_max)
        # Scripted cars brake to a standstill, never into reverse.
        accel = torch.maximum(accel, -st.speed.clamp(min=0) / dt)
        steer = steering_control(st, routes, st.lateral, p)
        return Control(accel=accel, steer=steer, must_yield=must_yield), nb
