"""The Intelligent Driver Model against its closed form and against highway-env's ``IDMVehicle``.

With :class:`IDMParams`' defaults (highway-env's): ``a = 3`` [m/s^2] (``comfort_acc_max``),
``b = 5`` [m/s^2] (``-comfort_acc_min``, so ``sqrt(a b) = sqrt(15) = 3.872983``), ``delta = 4``,
jam distance between centres ``d0 = 10`` [m] (``distance_wanted``), and the cars' default time
headway ``T = 1.5`` [s] (``VehicleState.time_wanted``). The acceleration behind a leader at centre
distance ``d`` is ``a (1 - (v / v0)^delta) - a (s* / d)^2`` with the desired gap
``s* = d0 + v T + v dv / (2 sqrt(a b))``.
"""

import math

import numpy as np
import pytest
import torch
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Obstacle

from mazone.core.control.idm import IDMParams, idm_free, idm_interaction
from mazone.core.dynamics import bicycle_step, clip_acceleration
from mazone.core.world import World
from mazone.scenarios.config import make_config
from mazone.scenarios.registry import build_scenario

P = IDMParams()
T = 1.5
"""Default desired time headway [s] (``VehicleState.time_wanted``, highway-env's ``TIME_WANTED``)."""
V0 = 30.0
"""Desired speed of the closed-form cases [m/s] (the highway's speed limit)."""
SQRT_AB = math.sqrt(15.0)
"""``sqrt(a b)`` of the defaults [m/s^2]."""

BATCH_SHAPES = [(1, 1), (3, 4), (2, 7)]
"""``[W, V]`` shapes the closed-form cases are tiled over."""

FREE_CASES = [
    # (v [m/s], expected a (1 - (v / 30)^4) [m/s^2])
    (0.0, 3.0),  # standing: the full comfortable acceleration
    (10.0, 3.0 * (1 - 1 / 81)),  # 2.962963
    (15.0, 3.0 * (1 - 1 / 16)),  # 2.8125
    (20.0, 3.0 * (1 - 16 / 81)),  # 2.407407
    (30.0, 0.0),  # at the desired speed
    (36.0, 3.0 * (1 - 1.2**4)),  # -3.2208: too fast, brakes
    (-5.0, 3.0),  # reversing counts as standing (max(v, 0))
]

FOLLOW_CASES = [
    # (v [m/s], dv = v - v_front [m/s], d [m], s* [m], interaction a (s* / d)^2 [m/s^2])
    (20.0, 5.0, 50.0, 40 + 100 / (2 * SQRT_AB), 3.359355),  # s* = 10 + 30 + 20 * 5 / 7.745967 = 52.909944
    (20.0, 0.0, 40.0, 40.0, 3.0),  # s* = 10 + 30 = d: the interaction is a itself
    (20.0, -5.0, 30.0, 40 - 100 / (2 * SQRT_AB), 2.446237),  # leader pulling away: s* = 27.090056
    (10.0, 10.0, 25.0, 25 + 100 / (2 * SQRT_AB), 6.898387),  # closing fast: s* = 37.909944
    (0.0, 0.0, 12.0, 10.0, 3.0 * (10 / 12) ** 2),  # standing: s* = d0, 2.083333
]


def _tiled(values: list[float], shape: tuple[int, int], seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """The cases ``values`` spread over a ``[W, V]`` batch in a random order (every case once at
    least when the batch is as large), and each slot's case index."""
    n = shape[0] * shape[1]
    idx = (torch.randperm(n, generator=torch.Generator().manual_seed(seed)) % len(values)).view(shape)
    return torch.tensor(values, dtype=torch.float32)[idx], idx


@pytest.mark.parametrize("shape", BATCH_SHAPES)
def test_free_road_acceleration(shape):
    v, idx = _tiled([c[0] for c in FREE_CASES], shape)
    expected = torch.tensor([c[1] for c in FREE_CASES])[idx]
    got = idm_free(v, torch.full(shape, V0), P)
    assert got.shape == shape
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("shape", BATCH_SHAPES)
def test_following_acceleration_and_desired_gap(shape):
    v, idx = _tiled([c[0] for c in FOLLOW_CASES], shape, seed=1)
    dv = torch.tensor([c[1] for c in FOLLOW_CASES])[idx]
    d = torch.tensor([c[2] for c in FOLLOW_CASES])[idx]
    s_star = torch.tensor([c[3] for c in FOLLOW_CASES])[idx]
    expected = torch.tensor([c[4] for c in FOLLOW_CASES])[idx]
    got = idm_interaction(v, dv, d, torch.full(shape, T), P.distance_wanted, P)
    assert got.shape == shape
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)
    # The interaction term is a (s* / d)^2: recover s* from it.
    torch.testing.assert_close(d * torch.sqrt(got / P.comfort_acc_max), s_star, rtol=1e-5, atol=1e-4)


def test_desired_gap_is_never_negative():
    """A leader pulling away fast makes ``s*`` negative; it is clamped to 0 (no pull towards it)."""
    # s* = 10 + 1.5 * 10 - 10 * 20 / 7.745967 = -0.82 < 0
    got = idm_interaction(torch.tensor([10.0]), torch.tensor([-20.0]), torch.tensor([30.0]), T, 10.0, P)
    assert got.tolist() == [0.0]


@pytest.mark.parametrize(
    "v,d_eq",
    [
        (15.0, 32.5 / math.sqrt(15 / 16)),  # s* = 10 + 22.5 = 32.5, 1 - (1/2)^4 = 15/16: 33.565856
        (20.0, 40.0 / math.sqrt(65 / 81)),  # s* = 10 + 30 = 40, 1 - (2/3)^4 = 65/81: 44.652504
    ],
)
def test_equilibrium_gap(v, d_eq):
    """Behind a leader at the same speed (``dv = 0``) the acceleration vanishes at
    ``d = s* / sqrt(1 - (v / v0)^delta)``, is positive farther and negative nearer."""
    d = torch.tensor([d_eq * 0.9, d_eq, d_eq * 1.1], dtype=torch.float64)
    vv = torch.full_like(d, v)
    a = idm_free(vv, torch.full_like(d, V0), P) - idm_interaction(vv, torch.zeros_like(d), d, T, 10.0, P)
    assert a[0] < -0.1 and abs(float(a[1])) < 1e-9 and a[2] > 0.1


def test_matches_highway_env_idm_acceleration():
    """Random ego / leader pairs on a straight road: mazone's IDM equals ``IDMVehicle.acceleration``,
    with the leader's velocity projected on the ego heading (``desired_gap(projected=True)``)."""
    rng = np.random.default_rng(0)
    road = Road(RoadNetwork.straight_road_network(lanes=1, length=1000.0, speed_limit=V0))
    n = 200
    ego_v, v_des = rng.uniform(0, 35, n), rng.uniform(5, V0, n)
    front_v, front_h, d = rng.uniform(0, 35, n), rng.uniform(-0.3, 0.3, n), rng.uniform(5, 120, n)
    ref_follow, ref_free = np.zeros(n), np.zeros(n)
    for i in range(n):
        ego = IDMVehicle(road, [100.0, 0.0], heading=0.0, speed=ego_v[i], target_speed=v_des[i])
        front = Vehicle(road, [100.0 + d[i], 0.0], heading=front_h[i], speed=front_v[i])
        ref_follow[i] = ego.acceleration(ego, front_vehicle=front)
        ref_free[i] = ego.acceleration(ego, front_vehicle=None)

    def t(x: np.ndarray) -> torch.Tensor:
        return torch.tensor(x, dtype=torch.float64).view(20, 10)  # a [W, V] batch

    v = t(ego_v)
    free = idm_free(v, t(v_des), P)
    dv = v - t(front_v) * torch.cos(t(front_h))
    follow = (free - idm_interaction(v, dv, t(d), T, P.distance_wanted, P)).flatten().numpy()
    np.testing.assert_allclose(free.flatten().numpy(), ref_free, rtol=1e-9, atol=1e-9)
    # highway-env squares a negative desired gap (a leader pulling away fast) into braking; mazone
    # clamps s* at 0 (no interaction then): the two agree wherever s* >= 0.
    s_star = (P.distance_wanted + v * T + v * dv / (2 * SQRT_AB)).flatten().numpy()
    ok = s_star >= 0
    assert ok.sum() > 0.9 * n  # nearly every pair is compared
    np.testing.assert_allclose(follow[ok], ref_follow[ok], rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(follow[~ok], free.flatten().numpy()[~ok])


FPS = 15
"""Simulation rate of highway-env's ``test_stop_before_obstacle`` [1/s]."""


def test_stop_before_obstacle_like_highway_env():
    """highway-env's ``test_stop_before_obstacle``: a car at 20 m/s, 80 m behind a standing
    obstacle, stops ``DISTANCE_WANTED`` before it within 1 m and at rest. mazone's IDM integrated
    with its bicycle step drives the same trajectory as highway-env's ``IDMVehicle``."""
    road = Road(RoadNetwork.straight_road_network(lanes=1))
    car = IDMVehicle(road=road, position=[0, 0], speed=20, heading=0)
    obstacle = Obstacle(road=road, position=[80, 0])
    road.vehicles.append(car)
    road.objects.append(obstacle)

    x, y, h, v = (torch.tensor([q], dtype=torch.float64) for q in (0.0, 0.0, 0.0, 20.0))
    v_des = torch.full_like(v, 20.0)  # highway-env's target speed defaults to the initial speed
    min_d = math.inf
    for _ in range(10 * FPS):
        road.act()
        road.step(dt=1 / FPS)
        d = 80.0 - x
        a = idm_free(v, v_des, P) - idm_interaction(v, v, d, T, P.distance_wanted, P)
        a = clip_acceleration(v, a.clamp(-P.acc_max, P.acc_max))
        x, y, h, v = bicycle_step(x, y, h, v, a, torch.zeros_like(a), 5.0, 1 / FPS)
        min_d = min(min_d, float(80.0 - x))
        assert float(x) == pytest.approx(car.position[0], abs=1e-6)
        assert float(v) == pytest.approx(car.speed, abs=1e-6)
    assert not car.crashed
    assert min_d > (car.LENGTH + obstacle.LENGTH) / 2  # never touched
    assert float(x) == pytest.approx(80.0 - P.distance_wanted, abs=1)
    assert float(y) == 0.0 and float(h) == 0.0
    assert float(v) == pytest.approx(0, abs=1)


def test_scripted_car_stops_behind_a_standing_car():
    """mazone's scripted controller (IDM, emergency brake, no reversing) on a one-lane highway:
    a car at 20 m/s, 80 m behind a standing car, stops without touching it, about ``d0`` from it."""
    cfg = make_config("highway", num_learned=1, num_scripted=1, traffic_density=0.0, lanes=1)
    w = World(cfg, num_worlds=1, seed=0, scenario=build_scenario(cfg))
    w.reset(seed=0, warmup_s=0.0, spawn_learned=False)
    # Slot 0 (learned, held at rest by zero commands) stands at s = 100 m; slot 1 (scripted) at 20 m.
    w.spawner.place_rows(
        torch.tensor([0, 0]),
        torch.tensor([0, 1]),
        torch.ones(2, dtype=torch.bool),
        torch.tensor([0, 0]),
        torch.tensor([100.0, 20.0]),
        torch.tensor([0.0, 20.0]),
        torch.ones(2),
        torch.full((2,), T),
        None,
    )
    w._refresh_control()
    min_gap = math.inf
    for _ in range(int(round(10 / w.dt))):
        w.step(torch.zeros(1, 1), torch.zeros(1, 1))
        st = w.state
        assert bool(st.alive.all()) and not bool(w.hit.any())
        min_gap = min(min_gap, float(st.x[0, 0] - st.x[0, 1]))
    st = w.state
    assert min_gap > float(st.length[0, 1])  # bumper to bumper: never touched
    assert float(st.speed[0, 1]) == pytest.approx(0.0, abs=1e-3)
    assert float(st.x[0, 0] - st.x[0, 1]) == pytest.approx(P.distance_wanted, abs=1)
    assert float(st.y[0, 1]) == pytest.approx(0.0, abs=1e-4)
    assert float(st.heading[0, 1]) == pytest.approx(0.0, abs=1e-4)
