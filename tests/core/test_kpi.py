"""Driving KPIs on constructed states: standing still, circling, lane keeping."""

import math

import pytest
from variant_worlds import make, place, step


def test_kpis_flag_standing_still():
    world, var = make(action_type="acc", max_steps=20)
    place(world, 0, 1, 100.0, 0.0)
    for _ in range(20):
        res = step(world, var, [[0.0]])
    assert bool(res.truncated[0, 0])
    k = var.last_kpis
    assert float(k["stationary_fraction"][0, 0]) == 1.0 and bool(k["standing_still"][0, 0])
    assert float(k["mean_speed"][0, 0]) == 0.0 and not bool(k["circling"][0, 0])


def test_kpis_flag_circling_and_not_lane_keeping():
    world, var = make(action_type="continuous", lanes=8, max_steps=100)
    place(world, 0, 3, 100.0, 5.0)
    for _ in range(100):
        step(world, var, [[0.0, 1.0]])  # full right lock at 5 m/s: circles of 5.6 m radius
    k = {n: float(v[0, 0]) for n, v in var.last_kpis.items()}
    assert k["mean_abs_yaw_rate"] == pytest.approx(5.0 * math.sin(math.atan(0.5)) / 2.5, rel=0.05)
    assert k["path_efficiency"] < 0.2 and bool(var.last_kpis["circling"][0, 0])
    world2, var2 = make(action_type="acc", max_steps=100)
    place(world2, 0, 1, 100.0, 20.0)
    for _ in range(30):
        step(world2, var2, [[0.0]])
    k2 = {n: float(v[0, 0]) for n, v in var2.last_kpis.items()}
    assert k2["path_efficiency"] == pytest.approx(1.0, abs=0.01) and not bool(var2.last_kpis["circling"][0, 0])
    assert k2["lane_keeping_error"] < 0.05 and k2["mean_speed"] == pytest.approx(20.0, abs=1e-4)
