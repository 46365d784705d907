"""Lane-controlled action types: the shared target-lane state and highway-env's ``meta`` actions."""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import gymnasium
import torch

from mazone.core.actions.base import ActionAdapter
from mazone.core.control.mobil import mobil

if TYPE_CHECKING:
    from mazone.core.protocols import WorldView

META_NAMES = ("LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER")
"""highway-env ``DiscreteMetaAction.ACTIONS_ALL`` order."""
META_SPEED_FRACTIONS = {"highway": (2 / 3, 5 / 6, 1.0), "intersection": (0.0, 0.45, 0.9)}
"""Target speeds of ``meta`` as fractions of the scenario's top speed limit: highway-env's
``[20, 25, 30]`` m/s on a 30 m/s highway and ``[0, 4.5, 9]`` m/s at its 10 m/s intersection."""
META_EXPERT_HORIZON = 2.0
"""``meta`` expert: horizon [s] of the scripted acceleration that sets its target speed."""
META_KP = 1 / 0.6
"""Speed-control gain [1/s] (highway-env ``ControlledVehicle.KP_A``)."""


class LaneActions(ActionAdapter):
    """Shared state of the lane-controlled action types: a target route per slot."""

    state_fields: ClassVar[tuple[str, ...]] = (*ActionAdapter.state_fields, "target", "origin")

    def __init__(self, world: WorldView) -> None:
        super().__init__(world)
        shape = (world.num_worlds, world.num_learned)
        self.target = torch.zeros(shape, dtype=torch.long, device=self.device)
        """``[W, L]`` route (lane) the lane controller steers to."""
        self.origin = torch.zeros_like(self.target)
        """``[W, L]`` route the car was on when its current lane change started."""
        self.lane_neighbors = world.scenario.lane_neighbors

    def _on_new(self, new: torch.Tensor) -> None:
        route = self.world.state.route[:, : self.num_learned]
        self.target.copy_(torch.where(new, route, self.target))
        self.origin.copy_(torch.where(new, route, self.origin))

    def _side_route(self, side: int) -> torch.Tensor:
        """Route of the lane left (0) / right (1) of each car's current route (-1: none)."""
        route = self.world.state.route[:, : self.num_learned]
        if self.lane_neighbors is None:
            return torch.full_like(route, -1)
        return self.lane_neighbors[route, side]

    def _settle(self) -> None:
        """A finished lane change (the car is on its target lane) becomes the new origin."""
        route = self.world.state.route[:, : self.num_learned]
        self.origin.copy_(torch.where(route == self.target, route, self.origin))


class MetaActions(LaneActions):
    """highway-env's ``DiscreteMetaAction``: a target lane (LANE_LEFT / LANE_RIGHT) and a target
    speed index (FASTER / SLOWER) over :data:`META_SPEED_FRACTIONS` of the top speed limit, tracked by
    the lane controller and the proportional speed controller ``accel = KP_A (v_target - v)``."""

    state_fields: ClassVar[tuple[str, ...]] = (*LaneActions.state_fields, "speed_idx")

    name = "meta"
    discrete = True

    def __init__(self, world: WorldView) -> None:
        super().__init__(world)
        if world.cfg.meta_target_speeds:
            self.speeds = torch.tensor(world.cfg.meta_target_speeds, dtype=torch.float32, device=self.device)
        else:
            frac = META_SPEED_FRACTIONS.get(world.scenario.name, META_SPEED_FRACTIONS["highway"])
            top = float(world.routes.speed_limit.max())
            self.speeds = torch.tensor(frac, dtype=torch.float32, device=self.device) * top
        """Target speeds [m/s]."""
        self.speed_idx = torch.zeros_like(self.target)

    def _make_space(self) -> gymnasium.Space:
        return gymnasium.spaces.Discrete(5)

    def _initial_last(self) -> float:
        return 1.0

    def command_features(self) -> list[tuple[str, float, float]]:
        """The speed the car is told to track and its lane change in progress (-1 left, +1 right):
        FASTER / SLOWER / LANE_* act on this state, so a policy needs it to know what they will do."""
        return [("command_target_speed", 0.0, float(self.speeds.max())), ("command_lane_change", -1.0, 1.0)]

    def command_state(self) -> torch.Tensor:
        route = self.world.state.route[:, : self.num_learned]
        change = torch.zeros_like(route, dtype=torch.float32)
        if self.lane_neighbors is not None:
            change = (self.target == self.lane_neighbors[route, 1]).float() - (
                self.target == self.lane_neighbors[route, 0]
            ).float()
        return torch.stack([self.speeds[self.speed_idx], change], -1)

    def _on_new(self, new: torch.Tensor) -> None:
        super()._on_new(new)
        v = self.world.state.speed[:, : self.num_learned]
        nearest = (v.unsqueeze(-1) - self.speeds).abs().argmin(-1)
        self.speed_idx.copy_(torch.where(new, nearest, self.speed_idx))

    def _command(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        self._settle()
        for side, code in ((0, 0), (1, 2)):  # LANE_LEFT, LANE_RIGHT; not a loop over cars
            cand = self._side_route(side)
            go = (actions == code) & (cand >= 0)
            self.target.copy_(torch.where(go, cand, self.target))
        n_s = self.speeds.numel()
        self.speed_idx.copy_((self.speed_idx + (actions == 3).long() - (actions == 4).long()).clamp(0, n_s - 1))
        v = self.world.state.speed[:, : self.num_learned]
        p = self.world.params
        accel = (META_KP * (self.speeds[self.speed_idx] - v)).clamp(-p.brake_max, p.acc_max)
        return accel, self.lane_steer(self.target)

    def expert(self) -> torch.Tensor:
        """The scripted driver's decision in the current state as meta actions ``[W, L]`` (labels
        for imitation, :mod:`mazone.policies.imitation`).

        Speed: FASTER / SLOWER towards the target speed nearest to the speed the scripted command
        (IDM behind the leader, emergency braking) would reach in :data:`META_EXPERT_HORIZON`
        seconds, IDLE when the current target is that one. Lane: MOBIL (the scripted cars' rule and
        parameters) evaluated for each learned car that is not changing lanes; a change to the left /
        right lane is LANE_LEFT / LANE_RIGHT, except where the speed decision is SLOWER: braking
        comes first, so a policy that misses the lane change still brakes behind a slower car (the
        expert's own trips are as safe and as fast either way; docs/training.md).
        """
        w, n_l = self.world, self.num_learned
        st = w.state
        route = st.route[:, :n_l]
        v = st.speed[:, :n_l]
        p = w.params
        # The speed the scripted command would reach in META_EXPERT_HORIZON s; its nearest target
        # speed is where the expert steers the speed index (one FASTER / SLOWER per step).
        reach = v + META_EXPERT_HORIZON * w.ctl.accel[:, :n_l]
        goal = (reach.unsqueeze(-1) - self.speeds).abs().argmin(-1)
        label = torch.where(goal > self.speed_idx, 3, torch.where(goal < self.speed_idx, 4, 1))
        if self.lane_neighbors is None:
            return label
        steady = (route == self.target) & (st.lateral[:, :n_l].abs() < 1.0) & st.alive[:, :n_l]
        active = torch.zeros_like(st.alive)
        active[:, :n_l] = steady
        choice = mobil(st, w.routes, self.lane_neighbors, p, w.nb, active)[:, :n_l]
        brake = label == 4
        label = torch.where((choice == self.lane_neighbors[route, 0]) & ~brake, 0, label)
        label = torch.where((choice == self.lane_neighbors[route, 1]) & ~brake, 2, label)
        return label


__all__ = ["META_EXPERT_HORIZON", "META_NAMES", "LaneActions", "MetaActions"]
