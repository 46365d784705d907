"""MOBIL lane changes (``mazone.core.control.mobil.mobil``) on hand-built two-lane highway scenes.

The scenes are mazone's ``highway`` world with ``lanes=2``: lane 0 (the left one, ``y = 0``) and
lane 1 (``y = 4`` m), 30 m/s speed limit, cars placed by hand. Every car's desired speed is the
limit (``v0 = 1``) and its time headway ``T = 1.5`` [s]. With :class:`IDMParams`' defaults
(``a = 3``, ``b = 5`` [m/s^2], ``delta = 4``, ``d0 = 10`` [m]) a car at 25 m/s accelerates on a free
road at ``3 (1 - (25 / 30)^4) = 1.553241`` [m/s^2], and behind a leader at the same speed at
centre distance ``d`` it loses ``3 (47.5 / d)^2`` to the interaction (``s* = 10 + 25 * 1.5``).

MOBIL changes lane iff the new follower is not made to brake harder than
``lane_change_max_braking = 2`` [m/s^2] (safety) and ``a_new - a_old + p (dn + do)`` reaches
``lane_change_min_gain = 0.2`` [m/s^2] (incentive; ``p``: politeness, 0 by default; a gain
equal to the threshold changes, as highway-env refuses only ``jerk < LANE_CHANGE_MIN_ACC_GAIN``).
mazone also refuses a gap shorter than a car length + 2 m before or behind and a gap a car two
lanes over could merge into; the scenes here keep clear of both, so that highway-env's
``IDMVehicle.mobil`` on the same cars takes the same decisions.
"""

import pytest
import torch
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle

from mazone.core.control.idm import IDMParams
from mazone.core.control.mobil import mobil
from mazone.core.neighbors import find_neighbors
from mazone.core.world import World
from mazone.scenarios.config import make_config
from mazone.scenarios.registry import build_scenario

EGO_S = 200.0
"""Arc length of the deciding car [m] (past the entry zone)."""
LANE_WIDTH = 4.0
"""Lane spacing of the straight highway [m] (highway-env's ``StraightLane.DEFAULT_WIDTH``)."""
FREE_25 = 3.0 * (1 - (25 / 30) ** 4)
"""Free-road IDM acceleration at 25 m/s towards 30 m/s [m/s^2]."""
S_STAR_25 = 10.0 + 25.0 * 1.5
"""Desired gap at 25 m/s behind a car at the same speed [m]."""


def _decide(cars: list[tuple[int, float, float]], p: IDMParams | None = None) -> int:
    """The lane car 0 of ``cars`` (``(lane, s [m], speed [m/s])`` each) chooses; the others do not decide."""
    n = len(cars)
    cfg = make_config("highway", num_learned=0, num_scripted=n, traffic_density=0.0, lanes=2)
    w = World(cfg, num_worlds=1, seed=0, scenario=build_scenario(cfg))
    w.reset(seed=0, warmup_s=0.0)
    w.spawner.place_rows(
        torch.zeros(n, dtype=torch.long),
        torch.arange(n),
        torch.ones(n, dtype=torch.bool),
        torch.tensor([c[0] for c in cars]),
        torch.tensor([c[1] for c in cars]),
        torch.tensor([c[2] for c in cars]),
        torch.ones(n),
        torch.full((n,), 1.5),
        None,
    )
    st = w.state  # the scene highway-env is given: x = s, y = lane * LANE_WIDTH, heading 0
    torch.testing.assert_close(st.x[0], torch.tensor([c[1] for c in cars]))
    torch.testing.assert_close(st.y[0], torch.tensor([c[0] * LANE_WIDTH for c in cars]))
    assert not st.heading.any()
    active = torch.zeros(1, n, dtype=torch.bool)
    active[0, 0] = True
    nb = find_neighbors(st, n - 1, k_first=True)
    choice = mobil(st, w.routes, w.scenario.lane_neighbors, p or w.params, nb, active)
    return int(choice[0, 0])


def _highway_env_decides(cars: list[tuple[int, float, float]], p: IDMParams | None = None) -> int:
    """The lane car 0 of ``cars`` chooses by highway-env's ``IDMVehicle.mobil`` on the same road."""
    p = p or IDMParams()
    road = Road(RoadNetwork.straight_road_network(lanes=2, length=600.0, speed_limit=30.0))
    vehicles = []
    for lane, s, v in cars:
        car = IDMVehicle(road, [s, lane * LANE_WIDTH], heading=0.0, speed=v, target_speed=30.0)
        car.POLITENESS = p.politeness
        car.LANE_CHANGE_MIN_ACC_GAIN = p.lane_change_min_gain
        car.LANE_CHANGE_MAX_BRAKING_IMPOSED = p.lane_change_max_braking
        vehicles.append(car)
    road.vehicles.extend(vehicles)
    ego, lane = vehicles[0], cars[0][0]
    target = ("0", "1", 1 - lane)
    return 1 - lane if ego.mobil(target) else lane


def _both(cars: list[tuple[int, float, float]], p: IDMParams | None = None) -> tuple[int, int]:
    return _decide(cars, p), _highway_env_decides(cars, p)


def _mirror(cars: list[tuple[int, float, float]], ego_lane: int) -> list[tuple[int, float, float]]:
    """The scene with the ego in ``ego_lane`` (written for the ego in lane 1, changing to lane 0)."""
    return cars if ego_lane == 1 else [(1 - lane, s, v) for lane, s, v in cars]


@pytest.mark.parametrize("ego_lane", [0, 1])
def test_change_lane_behind_a_slow_leader(ego_lane):
    """A leader at 15 m/s 30 m ahead: ``s* = 47.5 + 25 * 10 / (2 sqrt(15)) = 79.775`` [m], so the
    ego brakes at ``1.553241 - 3 (79.775 / 30)^2 = -19.66`` [m/s^2]; the empty lane gives the free
    ``1.553241``: a gain of 21.2 >= 0.2."""
    cars = _mirror([(1, EGO_S, 25.0), (1, EGO_S + 30.0, 15.0)], ego_lane)
    assert _both(cars) == (1 - ego_lane, 1 - ego_lane)


@pytest.mark.parametrize(
    "ego_lane,gap,change",
    [
        # Leader at the ego's speed: the gain is the interaction 3 (47.5 / gap)^2 the change removes.
        (1, 100.0, True),  # 0.676875
        (1, 170.0, True),  # 0.234221
        (1, 200.0, False),  # 0.169219 < 0.2
        (0, 170.0, True),
        (0, 200.0, False),
        (1, 300.0, False),  # 0.075208
    ],
)
def test_incentive_criterion(ego_lane, gap, change):
    """The change is taken iff the ego's gain ``a_new - a_old`` (politeness 0) reaches 0.2 [m/s^2]:
    the threshold gap is ``47.5 / sqrt(0.2 / 3) = 183.97`` [m]."""
    gain = 3 * (S_STAR_25 / gap) ** 2
    assert (gain >= IDMParams().lane_change_min_gain) == change  # the hand-computed gains above
    cars = _mirror([(1, EGO_S, 25.0), (1, EGO_S + gap, 25.0)], ego_lane)
    expected = 1 - ego_lane if change else ego_lane
    assert _both(cars) == (expected, expected)


@pytest.mark.parametrize(
    "ego_lane,rear_gap,safe",
    [
        # New follower at 25 m/s, rear_gap behind: it would brake at 1.553241 - 3 (47.5 / rear_gap)^2.
        (1, 40.0, False),  # -2.677 < -2: refused despite the slow leader
        (1, 43.0, False),  # -2.107
        (1, 45.0, True),  # -1.789
        (1, 50.0, True),  # -1.154
        (0, 40.0, False),
        (0, 50.0, True),
    ],
)
def test_safety_criterion(ego_lane, rear_gap, safe):
    """A change that makes the new follower brake harder than ``b_safe = 2`` [m/s^2] is refused,
    whatever the gain (here 21.2, behind a leader at 15 m/s 30 m ahead). The limit is
    ``rear_gap = 47.5 / sqrt(3.553241 / 3) = 43.65`` [m]."""
    pred = FREE_25 - 3 * (S_STAR_25 / rear_gap) ** 2
    assert (pred >= -IDMParams().lane_change_max_braking) == safe
    cars = _mirror([(1, EGO_S, 25.0), (1, EGO_S + 30.0, 15.0), (0, EGO_S - rear_gap, 25.0)], ego_lane)
    expected = 1 - ego_lane if safe else ego_lane
    assert _both(cars) == (expected, expected)


@pytest.mark.parametrize(
    "politeness,change",
    [
        (0.0, True),  # gain 0.676875
        (0.1, True),  # 0.676875 - 0.1 * 2.7075 = 0.406125
        (0.2, False),  # 0.676875 - 0.2 * 2.7075 = 0.135375 < 0.2
    ],
)
def test_politeness_towards_the_new_follower(politeness, change):
    """Leader at 25 m/s 100 m ahead (gain ``3 (47.5 / 100)^2 = 0.676875``); a new follower at
    25 m/s 50 m behind in the free lane loses ``dn = -3 (47.5 / 50)^2 = -2.7075`` [m/s^2] (safe:
    it still brakes at only 1.154). The change is taken iff ``0.676875 + p dn >= 0.2``."""
    p = IDMParams(politeness=politeness)
    cars = [(1, EGO_S, 25.0), (1, EGO_S + 100.0, 25.0), (0, EGO_S - 50.0, 25.0)]
    expected = 0 if change else 1
    assert _both(cars, p) == (expected, expected)


@pytest.mark.parametrize(
    "politeness,change",
    [
        (0.0, False),  # the ego gains nothing on a free road
        (0.01, False),  # 0.01 * 16.921875 = 0.169 < 0.2
        (0.1, True),  # 1.692
    ],
)
def test_politeness_towards_the_old_follower(politeness, change):
    """A free ego with a follower at 25 m/s 20 m behind, braking at ``1.553241 - 3 (47.5 / 20)^2``:
    leaving frees it to ``1.553241``, ``do = 3 (47.5 / 20)^2 = 16.921875`` [m/s^2]; the ego's
    own gain is 0. The change is taken iff ``p do >= 0.2``."""
    p = IDMParams(politeness=politeness)
    cars = [(1, EGO_S, 25.0), (1, EGO_S - 20.0, 25.0)]
    expected = 0 if change else 1
    assert _both(cars, p) == (expected, expected)


def test_random_scenes_decide_like_highway_env():
    """Random two-lane scenes: the same decision as highway-env's ``IDMVehicle.mobil``. Speeds of
    15 to 30 m/s keep every desired gap positive (where both IDMs agree) and every other car at
    least 8 m before or behind the ego (mazone also refuses a gap shorter than a car length + 2 m)."""
    gen = torch.Generator().manual_seed(0)
    taken = 0
    n_scenes = 40
    for _ in range(n_scenes):
        n = int(torch.randint(2, 6, (1,), generator=gen))
        cars = [(1, EGO_S, 15.0 + 15.0 * float(torch.rand(1, generator=gen)))]
        for _ in range(n - 1):
            side = 1.0 if float(torch.rand(1, generator=gen)) < 0.5 else -1.0
            ds = side * (8.0 + 90.0 * float(torch.rand(1, generator=gen)))
            lane = int(torch.randint(2, (1,), generator=gen))
            cars.append((lane, EGO_S + ds, 15.0 + 15.0 * float(torch.rand(1, generator=gen))))
        ours, theirs = _both(cars)
        assert ours == theirs, cars
        taken += ours == 0
    assert 0 < taken < n_scenes  # both decisions occur
