"""The bicycle model against highway-env's own ``Vehicle.step``."""

import numpy as np
import pytest
import torch
from highway_env.vehicle.kinematics import Vehicle

from mazone.core.dynamics import bicycle_step, clip_acceleration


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
