"""The bicycle model against highway-env's own ``Vehicle.step``."""

import numpy as np
import pytest
import torch
from highway_env.vehicle.kinematics import Vehicle

from mazone.core.dynamics import MAX_SPEED, MIN_SPEED, bicycle_step, clip_acceleration, limit_braking


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-9), (torch.float32, 1e-4)])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_highway_env_vehicle_step(dtype, tol, seed):
    rng = np.random.default_rng(seed)
    n, steps, dt = 16, 60, 1 / 15
    cars = [
        Vehicle(None, rng.uniform(-50, 50, 2), heading=rng.uniform(-np.pi, np.pi), speed=rng.uniform(-5, 35))
        for _ in range(n)
    ]
    x = torch.tensor([c.position[0] for c in cars], dtype=dtype)
    y = torch.tensor([c.position[1] for c in cars], dtype=dtype)
    h = torch.tensor([c.heading for c in cars], dtype=dtype)
    v = torch.tensor([c.speed for c in cars], dtype=dtype)
    for _ in range(steps):
        acc = rng.uniform(-5, 5, n)
        steer = rng.uniform(-np.pi / 4, np.pi / 4, n)
        for c, a, s in zip(cars, acc, steer, strict=True):
            c.act({"acceleration": a, "steering": s})
            c.step(dt)
        a_t = clip_acceleration(v, torch.tensor(acc, dtype=dtype))
        x, y, h, v = bicycle_step(x, y, h, v, a_t, torch.tensor(steer, dtype=dtype), 5.0, dt)
    ref = np.array([c.position for c in cars])
    got = torch.stack([x, y], -1).double().numpy()
    assert np.abs(got - ref).max() < tol
    assert np.abs(v.double().numpy() - np.array([c.speed for c in cars])).max() < tol * 10


def test_speed_bounds_like_highway_env():
    v = torch.tensor([45.0, -45.0, 10.0])
    a = clip_acceleration(v, torch.tensor([3.0, -3.0, 3.0]))
    assert a.tolist() == [-5.0, 5.0, 3.0]


def test_straight_line_closed_form():
    x, y, h, v = bicycle_step(
        torch.tensor(0.0),
        torch.tensor(0.0),
        torch.tensor(0.0),
        torch.tensor(10.0),
        torch.tensor(2.0),
        torch.tensor(0.0),
        5.0,
        0.5,
    )
    assert float(x) == pytest.approx(5.0) and float(y) == 0.0 and float(h) == 0.0 and float(v) == pytest.approx(11.0)


@pytest.mark.parametrize("shape", [(1, 1), (4, 8)])
def test_batched_state_matches_highway_env_every_step(shape):
    """A ``[W, V]`` batch in float32 (the engine's dtype): position, heading and speed equal
    highway-env's float64 ``Vehicle.step`` to float32 tolerance after every step, with per-car
    lengths and speeds past the +-40 m/s bounds (the speed clip acts)."""
    rng = np.random.default_rng(7)
    n, steps, dt = int(np.prod(shape)), 90, 0.1
    lengths = rng.uniform(3.5, 12.0, n)
    cars = []
    for length in lengths:
        car = Vehicle(None, rng.uniform(-100, 100, 2), heading=rng.uniform(-np.pi, np.pi), speed=rng.uniform(-45, 45))
        car.LENGTH = length
        cars.append(car)

    def f32(values: np.ndarray | list[float]) -> torch.Tensor:
        return torch.tensor(np.asarray(values), dtype=torch.float32).view(shape)

    x, y = f32([c.position[0] for c in cars]), f32([c.position[1] for c in cars])
    h, v = f32([c.heading for c in cars]), f32([c.speed for c in cars])
    length = f32(lengths)
    for _ in range(steps):
        acc, steer = rng.uniform(-6, 6, n), rng.uniform(-np.pi / 3, np.pi / 3, n)
        for c, a, s in zip(cars, acc, steer, strict=True):
            c.act({"acceleration": a, "steering": s})
            c.step(dt)
        x, y, h, v = bicycle_step(x, y, h, v, clip_acceleration(v, f32(acc)), f32(steer), length, dt)
        assert x.shape == shape and x.dtype == torch.float32
        pos = np.array([c.position for c in cars])
        scale = 1 + np.abs(pos).max()
        np.testing.assert_allclose(x.flatten().double().numpy(), pos[:, 0], rtol=0, atol=2e-6 * scale)
        np.testing.assert_allclose(y.flatten().double().numpy(), pos[:, 1], rtol=0, atol=2e-6 * scale)
        np.testing.assert_allclose(h.flatten().double().numpy(), [c.heading for c in cars], rtol=0, atol=1e-4)
        np.testing.assert_allclose(v.flatten().double().numpy(), [c.speed for c in cars], rtol=0, atol=1e-4)


def test_speed_clip_matches_highway_env_clip_actions():
    """``clip_acceleration`` equals ``Vehicle.clip_actions`` on random speeds on both sides of the
    bounds: past ``MAX_SPEED`` an acceleration is cut to ``MAX_SPEED - v`` (a pull back within one
    second), past ``MIN_SPEED`` raised to ``MIN_SPEED - v``; inside the bounds it is unchanged."""
    rng = np.random.default_rng(3)
    speeds = np.concatenate([rng.uniform(-60, 60, 500), [40.0, -40.0, 40.5, -40.5]])
    accels = rng.uniform(-10, 10, speeds.size)
    ref = []
    for v, a in zip(speeds, accels, strict=True):
        car = Vehicle(None, [0.0, 0.0], speed=v)
        car.act({"acceleration": a, "steering": 0.0})
        car.clip_actions()
        ref.append(car.action["acceleration"])
    got = clip_acceleration(torch.tensor(speeds), torch.tensor(accels)).numpy()
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
    inside = np.abs(speeds) <= 40.0
    np.testing.assert_array_equal(got[inside], accels[inside])
    assert (got[speeds > 40.0] <= 40.0 - speeds[speeds > 40.0] + 1e-12).all()


def test_speed_stays_bounded_under_full_throttle():
    """With the clip, a car under a constant 6 m/s^2 command settles at ``MAX_SPEED`` (overshoot of at
    most one step's acceleration), and the same in reverse at ``MIN_SPEED``."""
    x = y = h = torch.zeros(2)
    v = torch.tensor([35.0, -35.0])
    for _ in range(100):
        a = clip_acceleration(v, torch.tensor([6.0, -6.0]))
        x, y, h, v = bicycle_step(x, y, h, v, a, torch.zeros(2), 5.0, 0.1)
        assert float(v[0]) <= MAX_SPEED + 0.6 + 1e-5 and float(v[1]) >= MIN_SPEED - 0.6 - 1e-5
    assert float(v[0]) == pytest.approx(MAX_SPEED, abs=0.6) and float(v[1]) == pytest.approx(MIN_SPEED, abs=0.6)


@pytest.mark.parametrize("dt", [0.1, 1 / 15, 0.05])
@pytest.mark.parametrize("floor", [0.0, -0.7, -3.0])
def test_limit_braking_stops_exactly_at_the_floor(dt, floor):
    """A full brake at any speed ends the step at ``floor`` or above, never an ulp below (float32
    rounding of ``speed + accel * dt``), and within rounding of it. Accelerations
    above the limit, and cars already below the floor, are left alone."""
    gen = torch.Generator().manual_seed(0)
    v = torch.cat([torch.rand(100_000, generator=gen) * 30 + floor, torch.rand(10_000, generator=gen) * 1e-3 + floor])
    a = limit_braking(v, torch.full_like(v, -1e6), dt, floor)
    v_new = bicycle_step(v, v, v, v, a, torch.zeros_like(v), 5.0, dt)[3]
    assert bool((v_new >= floor).all())
    assert float((v_new - floor).max()) < 1e-5
    gas = torch.full_like(v, 2.0)
    assert torch.equal(limit_braking(v, gas, dt, floor), gas)
    below = torch.tensor([floor - 1.0])
    assert float(limit_braking(below, torch.tensor([-8.0]), dt, floor)) == 0.0
