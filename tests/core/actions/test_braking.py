"""Brakes that stop: every action type's braking command brings a car at speed to rest and holds it
there, never below 0; only ``continuous`` reverses, and only up to ``max_reverse_speed``."""

import pytest
from variant_worlds import make, place, step

HOLD_S = 8.0
"""How long each braking command is held [s]."""
START_SPEED = 15.0
"""Speed the braking starts from [m/s] (``discrete36``, whose only brake is its 1 m/s^2 of zero
throttle, from a third of it)."""

BRAKES = [
    # action type, scenario, route, braking action, start speed [m/s], time to rest [s]
    ("continuous", "highway", 1, [[-1.0, 0.0]], START_SPEED, START_SPEED / 5.0),
    ("steer_gas_brake", "highway", 1, [[0.0, 0.0, 1.0]], START_SPEED, START_SPEED / 8.0),
    ("discrete5", "highway", 1, [4], START_SPEED, START_SPEED / 8.0),
    ("discrete36", "highway", 1, [16], START_SPEED / 3, START_SPEED / 3 / 1.0),  # steer 0, throttle 0
    ("acc", "highway", 1, [[-1.0]], START_SPEED, START_SPEED / 5.0),
    ("meta", "intersection", 0, [4], START_SPEED, HOLD_S),  # SLOWER: target speed 0, approached exponentially
    ("maneuver", "highway", 1, [0], START_SPEED, HOLD_S),  # follow_lane behind a car at rest: IDM brakes
]


def _brake(action_type, scenario, route, action, speed, **cfg):
    """Speeds [m/s] of a learned car braking from ``speed`` [m/s] for ``HOLD_S``."""
    world, var = make(scenario, action_type=action_type, **cfg)
    place(world, 0, route, 40.0, speed)
    if action_type == "maneuver":  # the maneuver agent brakes through IDM: a car at rest ahead
        place(world, 1, route, 110.0, 0.0)
        world.state.v0[0, 1] = 0.0
        world._refresh_control()
    speeds = []
    for _ in range(round(HOLD_S / world.dt)):
        step(world, var, action)
        assert bool(world.state.alive[0, 0])
        speeds.append(float(world.state.speed[0, 0]))
    return speeds, world.dt


@pytest.mark.parametrize("action_type,scenario,route,action,speed,t_stop", BRAKES, ids=[b[0] for b in BRAKES])
def test_braking_stops_and_never_reverses(action_type, scenario, route, action, speed, t_stop):
    speeds, dt = _brake(action_type, scenario, route, action, speed)
    assert min(speeds) >= 0.0
    # the step after the one it stops on (float rounding of the approach), or the last
    at_rest = min(round(t_stop / dt), len(speeds) - 1)
    assert max(speeds[at_rest:]) == pytest.approx(0.0, abs=1e-3)
    if t_stop < HOLD_S:  # constant deceleration: exactly 0 from the step it stops on
        assert speeds[at_rest:] == [0.0] * len(speeds[at_rest:])


@pytest.mark.parametrize("action_type,scenario,route,action,speed,t_stop", BRAKES, ids=[b[0] for b in BRAKES])
def test_only_continuous_reverses_up_to_max_reverse_speed(action_type, scenario, route, action, speed, t_stop):
    speeds, dt = _brake(action_type, scenario, route, action, speed, max_reverse_speed=3.0)
    if action_type != "continuous":
        assert min(speeds) >= 0.0
        return
    # 3 s to rest at 5 m/s^2, then 0.6 s to -3 m/s, held there
    assert min(speeds) >= -3.0
    assert speeds[-1] == pytest.approx(-3.0, abs=1e-5)
    assert speeds[round(3.6 / dt) :] == pytest.approx([-3.0] * (len(speeds) - round(3.6 / dt)), abs=1e-5)


@pytest.mark.parametrize("value", [-0.5, 5.5])
def test_max_reverse_speed_is_validated(value):
    with pytest.raises(ValueError, match="max_reverse_speed"):
        make(max_reverse_speed=value)
