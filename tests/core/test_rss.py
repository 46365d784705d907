"""The RSS lane-change mask (``rss.side_safety`` through the maneuver actions) on constructed states."""

import numpy as np
from variant_worlds import make, place, step

from mazone.core import rss


def test_mask_forbids_lane_change_next_to_a_car_and_allows_into_free_lane():
    world, var = make(action_type="maneuver")
    place(world, 0, 1, 100.0, 25.0)
    place(world, 1, 0, 100.0, 25.0)  # alongside on the left
    mask = var.action_mask()[0, 0].tolist()
    assert mask == [True, True, True, False, True, False]
    step(world, var, [3])  # masked: executed as follow_lane
    assert int(var.actions.executed[0, 0]) == 0 and int(var.actions.target[0, 0]) == 1


def test_mask_forbids_cutting_in_front_of_a_fast_follower():
    world, var = make(action_type="maneuver")
    place(world, 0, 1, 100.0, 25.0)
    place(world, 1, 0, 85.0, 30.0)  # 10 m bumper gap behind on the left, 5 m/s faster
    assert not bool(var.action_mask()[0, 0, 3])
    world2, var2 = make(action_type="maneuver")
    place(world2, 0, 1, 100.0, 25.0)
    place(world2, 1, 0, 250.0, 25.0)  # far ahead on the left
    assert bool(var2.action_mask()[0, 0, 3])


def _brute_force_safe(world, side):
    """Independent check: every car in the target lane keeps the RSS longitudinal distance."""
    st = world.state
    p = rss.RSSParams()
    route = int(st.route[0, 0])
    target = int(world.scenario.lane_neighbors[route, side])
    if target < 0:
        return False
    s0, v0, l0 = float(st.s[0, 0]), float(st.speed[0, 0]), float(st.length[0, 0])
    for j in range(1, st.x.shape[1]):
        if not bool(st.alive[0, j]) or int(st.route[0, j]) != target:
            continue
        ds, vj = float(st.s[0, j]) - s0, float(st.speed[0, j])
        gap = abs(ds) - (l0 + float(st.length[0, j])) / 2
        rear, front = (v0, vj) if ds > 0 else (vj, v0)
        need = rear * p.response_time + 0.5 * p.accel_max * p.response_time**2
        need += (rear + p.response_time * p.accel_max) ** 2 / (2 * p.brake_min) - front**2 / (2 * p.brake_max)
        if gap < max(need, 0.0):
            return False
    return True


def test_mask_never_allows_an_unsafe_lane_change_on_random_constructed_states():
    rng = np.random.default_rng(0)
    allowed = unsafe_seen = 0
    for _ in range(60):
        world, var = make(action_type="maneuver", num_scripted=5)
        place(world, 0, 1, 200.0, float(rng.uniform(15, 30)))
        for j in range(1, 6):
            place(world, j, int(rng.integers(0, 3)), float(200 + rng.uniform(-70, 70)), float(rng.uniform(10, 35)))
        mask = var.action_mask()[0, 0]
        for side, code in ((0, 3), (1, 4)):
            safe = _brute_force_safe(world, side)
            unsafe_seen += not safe
            if bool(mask[code]):
                allowed += 1
                assert safe, f"mask allowed an unsafe lane change to side {side}"
    assert allowed > 5 and unsafe_seen > 20
