"""Action adapters on constructed states: the action tables, meta and ACC control, the maneuver abort."""

import math

import numpy as np
import pytest
from variant_worlds import make, place, step


@pytest.mark.parametrize(
    "action_type,action,accel,steer",
    [
        ("discrete5", 3, 0.9 * 5.0, 0.0),
        ("discrete5", 4, -8.0, 0.0),
        ("discrete5", 1, 0.0, -0.6 * math.pi / 4),
        ("discrete36", 35, 5.0, 0.9 * math.pi / 4),
        ("discrete36", 17, 0.3 * 5.0, 0.0),
        ("discrete36", 0, -1.0, -0.9 * math.pi / 4),
        ("steer_gas_brake", [[0.5, 0.2, 0.1]], 0.2 * 5.0 - 0.1 * 8.0, 0.5 * math.pi / 4),
    ],
)
def test_action_tables(action_type, action, accel, steer):
    world, var = make(action_type=action_type)
    place(world, 0, 1, 100.0, 20.0)
    step(world, var, [action] if np.ndim(action) == 0 else action)
    assert float(world.state.accel[0, 0]) == pytest.approx(accel, abs=1e-5)
    assert float(world.state.steer[0, 0]) == pytest.approx(steer, abs=1e-5)


def test_meta_changes_lane_and_tracks_target_speed():
    world, var = make(action_type="meta")
    place(world, 0, 1, 50.0, 25.0)
    step(world, var, [0])  # LANE_LEFT
    for _ in range(40):
        step(world, var, [1])  # IDLE
    assert int(world.state.route[0, 0]) == 0
    assert abs(float(world.state.lateral[0, 0])) < 0.3
    for _ in range(2):
        step(world, var, [3])  # FASTER twice: the top target speed (30 m/s)
    for _ in range(60):
        step(world, var, [1])
    assert float(world.state.speed[0, 0]) == pytest.approx(30.0, abs=0.3)


def test_acc_keeps_the_lane():
    world, var = make(action_type="acc")
    place(world, 0, 2, 50.0, 20.0)
    world.state.lateral[0, 0] = 0.0
    world.state.y[0, 0] += 1.0  # 1 m right of the lane centre
    for _ in range(50):
        step(world, var, [[0.2]])
    assert abs(float(world.state.lateral[0, 0])) < 0.1
    assert float(world.state.accel[0, 0]) == pytest.approx(1.0, abs=1e-5)


def test_abort_only_during_a_lane_change():
    world, var = make(action_type="maneuver")
    place(world, 0, 1, 100.0, 25.0)
    assert not bool(var.action_mask()[0, 0, 5])
    step(world, var, [4])  # lane change right
    assert bool(var.action_mask()[0, 0, 5]) and not bool(var.action_mask()[0, 0, 4])
    step(world, var, [5])  # abort: back to lane 1
    assert int(var.actions.target[0, 0]) == 1
