"""highway-env's roundabout (``RoundaboutEnv._make_road``): a two-lane ring of radius 20 / 24 m and
four access roads of 170 m, with a 10 m/s speed limit (:data:`SPEED_LIMIT`).

Routes: from each entry (0 south, 1 east, 2 north, 3 west) to each exit, counter-clockwise on the
outer ring lane: the first exit is a right turn, then straight, left and a U-turn
(``RoundaboutConfig.routes`` selects the kinds learned cars take). highway-env's access lanes end
about 5.6 m from the ring (its vehicles jump onto the next lane); mazone adds a straight
connector lane at each entry and exit so that every route is one continuous polyline.

Right of way: circulating cars have priority. A car approaching the ring holds at its stop line
(:data:`STOP_BEFORE` before the end of its access lane) while a car on the ring would reach its
merge point before it has entered and cleared it plus :data:`GAP_TIME` (:class:`RingYield`, batched
gap acceptance: the scenario rule the world applies to the scripted commands); cars sharing the
ring follow each other by IDM.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace
from typing import TYPE_CHECKING

import numpy as np
import torch
from highway_env.envs.roundabout_env import RoundaboutEnv
from highway_env.road.lane import LineType, StraightLane
from highway_env.road.road import RoadNetwork

from mazone.core.control.idm import IDMParams, idm_free, idm_interaction
from mazone.core.geometry.road import RouteSet, RouteSpec, compile_routes
from mazone.core.scenario import ScenarioDef, pad_rows
from mazone.scenarios.config import RoundaboutConfig

if TYPE_CHECKING:
    from mazone.core.state import VehicleState

RING = ("se", "ex", "ee", "nx", "ne", "wx", "we", "sx")
"""Ring nodes in driving order (entries at even, exits at odd positions)."""
ENTRIES = ("s", "e", "n", "w")
TURN_KINDS = ("right", "straight", "left", "u_turn")
"""Exit ``j`` after entering is the ``j``-th exit counter-clockwise."""
RING_LANE = 1
"""Index of the outer ring lane (radius 24 m)."""
SPEED_LIMIT = 10.0
"""Speed limit of every lane [m/s]. highway-env marks the lanes 20 m/s, but its roundabout cars
drive 8 - 16 m/s and the ring's curve speed is 8.5 m/s; the right-of-way timing assumes cars
reach about the limit, so mazone uses the intersection's 10 m/s."""
STOP_BEFORE = 3.0
"""Stop line before the end of the access lane [m]: the ring's conflict zones start 1 m before that
end, and a car held at the line must stay clear of them."""

GAP_TIME = 2.0
"""Accepted time gap to a circulating car [s]."""
ENTRY_SPEED = 3.0
"""Lowest speed assumed for a car entering the ring [m/s]."""
APPROACH_RANGE = 60.0
"""A car yields to the ring from this far before its stop line [m]."""
STOP_DECEL = 5.0
"""Deceleration [m/s^2] at which a car must still be able to stop at its line to yield."""

_CACHE: dict[tuple, ScenarioDef] = {}


def make_network() -> RoadNetwork:
    """highway-env's roundabout network plus the entry / exit connector lanes."""
    holder = SimpleNamespace(
        config={"show_trajectories": False, "neighbour_vehicles_connected_lanes": False},
        np_random=np.random.default_rng(0),
    )
    RoundaboutEnv._make_road(holder)  # type: ignore[arg-type]
    net = holder.road.network
    c = LineType.CONTINUOUS
    for d in ENTRIES:
        entry, exit_ = f"{d}e", f"{d}x"
        i_in, i_out = RING.index(entry), RING.index(exit_)
        access = net.get_lane((f"{d}es", entry, 0))
        ring_in = net.get_lane((entry, RING[(i_in + 1) % 8], RING_LANE))
        start, end = access.position(access.length, 0), ring_in.position(0, 0)
        net.add_lane(f"{d}ej", f"{d}ec", StraightLane(start, end, line_types=(c, c)))
        ring_out = net.get_lane((RING[(i_out - 1) % 8], exit_, RING_LANE))
        leave = net.get_lane((exit_, f"{d}xs", 0))
        start, end = ring_out.position(ring_out.length, 0), leave.position(0, 0)
        net.add_lane(f"{d}xj", f"{d}xc", StraightLane(start, end, line_types=(c, c)))
    for tos in net.graph.values():
        for lanes in tos.values():
            for lane in lanes:
                lane.speed_limit = SPEED_LIMIT
    return net


def _route_lanes(k: int, turn: int) -> tuple[tuple[str, str, int], ...]:
    """Lanes from entry ``k`` to its ``turn``-th exit (0: first exit, a right turn)."""
    d = ENTRIES[k]
    lanes = [(f"{d}er", f"{d}es", 0), (f"{d}es", f"{d}e", 0), (f"{d}ej", f"{d}ec", 0)]
    start = RING.index(f"{d}e")
    stop = start + 1 + 2 * turn
    lanes += [(RING[i % 8], RING[(i + 1) % 8], RING_LANE) for i in range(start, stop)]
    x = RING[stop % 8]
    xd = x[0]
    lanes += [(f"{xd}xj", f"{xd}xc", 0), (x, f"{xd}xs", 0), (f"{xd}xs", f"{xd}xr", 0)]
    return tuple(lanes)


def build(cfg: RoundaboutConfig) -> ScenarioDef:
    """Compile the roundabout for ``cfg`` (cached on the routes in play)."""
    key = (tuple(cfg.routes),)
    if key in _CACHE:
        return _CACHE[key]
    net = make_network()
    specs: list[RouteSpec] = []
    scripted_rows: list[list[int]] = [[] for _ in ENTRIES]
    learned_rows: list[list[int]] = [[] for _ in ENTRIES]
    for k in range(4):
        for turn, kind in enumerate(TURN_KINDS):
            lanes = _route_lanes(k, turn)
            lens = [net.get_lane(ln).length for ln in lanes]
            access = lens[0] + lens[1]
            exit_start = sum(lens[:-1])
            specs.append(
                RouteSpec(
                    lanes=lanes,
                    spawn_s=10.0,
                    arrive_s=exit_start + 25.0,
                    end_s=exit_start + 40.0,
                    learned_spawn=(20.0, 110.0),
                    entry=k,
                    stop_s=access - STOP_BEFORE,
                )
            )
            scripted_rows[k].append(len(specs) - 1)
            if kind in cfg.routes:
                learned_rows[k].append(len(specs) - 1)
    routes = compile_routes(net, specs)
    # Entry yielding is the gap acceptance of :class:`RingYield` (a pair of routes can meet at two
    # entries, which one conflict zone per pair cannot describe).
    conflicts = None
    cells = [(k, 20.0 + 22.0 * b + 1.0, 20.0 + 22.0 * b + 5.0) for k in range(4) for b in range(4)]
    sd = ScenarioDef(
        name="roundabout",
        network=net,
        routes=routes,
        conflicts=conflicts,
        lane_neighbors=None,
        entry_routes=pad_rows(scripted_rows),
        learned_routes=pad_rows(learned_rows),
        learned_cells=torch.tensor(cells, dtype=torch.float32),
        trip_length=None,
        off_road_lateral=4.0,
        speed_scale=15.0,
        extent=(-180.0, 180.0, -180.0, 180.0),
        rules=(RingYield.from_routes(routes, net),),
    )
    _CACHE[key] = sd
    return sd


@dataclass(frozen=True)
class RingYield:
    """Batched gap acceptance at the ring's entries, for every car of a roundabout world (a
    :class:`mazone.core.scenario.ScenarioRule`).

    Attributes:
        merge_s: ``[R]`` arc length [m] of each route's merge point (start of its first ring lane).
        pass_s: ``[R, R]`` arc length [m] at which route ``b`` passes route ``a``'s merge point
            (``nan``: never).
    """

    merge_s: torch.Tensor
    pass_s: torch.Tensor

    @classmethod
    def from_routes(cls, routes: RouteSet, net: RoadNetwork) -> RingYield:
        """The merge points and passing arc lengths of the roundabout's ``routes`` on ``net``."""
        specs = routes.specs
        r_n = len(specs)
        merge = np.zeros(r_n)
        passing = np.full((r_n, r_n), np.nan)
        for a, sa in enumerate(specs):
            lens = np.cumsum([net.get_lane(k).length for k in sa.lanes])
            merge[a] = lens[2]
            entry = sa.lanes[3][0]
            into = (RING[(RING.index(entry) - 1) % 8], entry, RING_LANE)
            for b, sb in enumerate(specs):
                if sb.entry != sa.entry and into in sb.lanes:
                    m = sb.lanes.index(into)
                    passing[a, b] = float(np.sum([net.get_lane(k).length for k in sb.lanes[: m + 1]]))
        dev = routes.points.device
        return cls(
            merge_s=torch.as_tensor(merge, dtype=torch.float32, device=dev),
            pass_s=torch.as_tensor(passing, dtype=torch.float32, device=dev),
        )

    def to(self, device: torch.device | str) -> RingYield:
        """The rule with its tables on ``device``."""
        return RingYield(merge_s=self.merge_s.to(device), pass_s=self.pass_s.to(device))

    def must_yield(self, st: VehicleState, routes: RouteSet, p: IDMParams) -> torch.Tensor:
        """``[W, V]`` cars that must hold at their stop line now."""
        half = st.length / 2
        front = st.s + half
        merge = self.merge_s[st.route]
        stop = routes.stop_s[st.route]
        approaching = st.alive & (front < merge + 0.5) & (front > stop - APPROACH_RANGE)
        can_stop = (stop - p.stop_margin - front) > st.speed**2 / (2 * STOP_DECEL) - 0.5
        r_n = routes.num_routes
        pass_j = self.pass_s.reshape(-1)[st.route.unsqueeze(2) * r_n + st.route.unsqueeze(1)]  # [W, i, j]
        d_j = pass_j - (st.s + half).unsqueeze(1)  # j's front to i's merge point
        near = torch.isfinite(pass_j) & st.alive.unsqueeze(1) & (d_j > -(st.length.unsqueeze(1) + 2.0))
        # j's time to i's merge point at the larger of its speed and its desired speed there: a
        # car that has just entered the ring upstream is slow but accelerates (judged at its
        # current speed, it looked 14 s away to an entering car that then committed; it arrived
        # in 6).
        v_des = st.v0 * routes.gather(routes.speed_profile, st.route, routes.point_index(st.s))
        v_j = torch.maximum(st.speed, v_des).clamp(min=1.0)
        t_j = d_j.clamp(min=0.0) / v_j.unsqueeze(1)
        t_i = (merge - front + st.length + 4.0).clamp(min=0.0) / st.speed.clamp(min=ENTRY_SPEED)
        conflict = near & (t_j < (t_i + GAP_TIME).unsqueeze(2))
        return approaching & can_stop & conflict.any(-1)

    def apply(
        self, st: VehicleState, routes: RouteSet, p: IDMParams, accel: torch.Tensor, dt: float
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Hold the yielding cars: ``accel`` limited by IDM braking to the stop line, and the cars held."""
        yield_ = self.must_yield(st, routes, p)
        if bool(yield_.any()):
            stop = routes.stop_s[st.route]
            d = (stop - st.s).clamp(min=0.05)
            v_des = st.v0 * routes.gather(routes.speed_profile, st.route, routes.point_index(st.s + 2.0))
            a_stop = idm_free(st.speed, v_des, p) - idm_interaction(
                st.speed, st.speed, d, st.time_wanted, st.length / 2 + p.stop_margin, p
            )
            a_stop = torch.maximum(a_stop.clamp(-p.brake_max, p.acc_max), -st.speed.clamp(min=0) / dt)
            accel = torch.where(yield_, torch.minimum(accel, a_stop), accel)
        return accel, yield_


__all__ = ["RING", "TURN_KINDS", "RingYield", "build", "make_network"]
