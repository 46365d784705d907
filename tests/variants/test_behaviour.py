"""Variants on constructed states: action mappings, RSS masks, reward terms by hand, KPIs."""

import math

import numpy as np
import pytest
from variant_worlds import make, place, step

from mazone.core import rss


# ----------------------------------------------------------------------------- action mappings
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


# ----------------------------------------------------------------------------- RSS mask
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


def test_abort_only_during_a_lane_change():
    world, var = make(action_type="maneuver")
    place(world, 0, 1, 100.0, 25.0)
    assert not bool(var.action_mask()[0, 0, 5])
    step(world, var, [4])  # lane change right
    assert bool(var.action_mask()[0, 0, 5]) and not bool(var.action_mask()[0, 0, 4])
    step(world, var, [5])  # abort: back to lane 1
    assert int(var.actions.target[0, 0]) == 1


# ----------------------------------------------------------------------------- reward terms by hand
def test_acc_paper_terms_by_hand():
    world, var = make(action_type="acc", reward="acc_paper")
    place(world, 0, 1, 100.0, 20.0)
    res = step(world, var, [[0.4]])  # 2 m/s^2 after 0 m/s^2
    t = {k: float(v[0, 0]) for k, v in res.terms.items()}
    assert t["speed_ex"] == pytest.approx(20.2 / 30.0, rel=1e-5)
    assert t["acc_sq"] == pytest.approx(4.0, rel=1e-5)
    assert t["jerk_abs"] == pytest.approx(20.0, rel=1e-4)
    assert t["rss_violation"] == 0.0 and t["terminal"] == 0.0
    assert float(res.reward[0, 0]) == pytest.approx(0.07 * 20.2 / 30 - 0.02 * 4 - 0.0001 * 20, abs=1e-5)


def test_rss_violation_and_speeding_terminal():
    world, var = make(action_type="acc", reward="acc_paper")
    place(world, 0, 1, 100.0, 20.0)
    place(world, 1, 1, 115.0, 20.0)  # 10 m bumper gap; RSS needs 40.4 m at 20 m/s
    res = step(world, var, [[0.0]])
    assert float(res.terms["rss_violation"][0, 0]) == 1.0
    world2, var2 = make(action_type="acc", reward="acc_paper")
    place(world2, 0, 1, 100.0, 37.0)  # above 1.2 x 30 m/s
    assert float(step(world2, var2, [[0.0]]).terms["terminal"][0, 0]) == 1.0


def test_maneuver_paper_overtaking_and_overtaken_by_hand():
    world, var = make(action_type="maneuver", reward="maneuver_paper")
    place(world, 0, 0, 100.0, 30.0)
    place(world, 1, 1, 100.5, 20.0)  # on the right, 0.5 m ahead, 10 m/s slower
    res = step(world, var, [0])
    t = {k: float(v[0, 0]) for k, v in res.terms.items()}
    assert t["overtaking"] == 1.0 and t["overtaken_right"] == 0.0 and t["right_lane_available"] == 0.0
    v = float(world.state.speed[0, 0])
    a = float(world.state.accel[0, 0])
    expect = 0.03 * (v / 30) ** 3 - 0.0005 * min(a, 0) ** 2 + 0.07 * 1.0
    assert float(res.reward[0, 0]) == pytest.approx(expect, abs=1e-5)
    world2, var2 = make(action_type="maneuver", reward="maneuver_paper")
    place(world2, 0, 0, 100.0, 20.0)
    place(world2, 1, 1, 95.0, 28.0)  # faster car close behind on the right
    t2 = step(world2, var2, [0]).terms
    assert float(t2["overtaken_right"][0, 0]) == 1.0 and float(t2["overtaking"][0, 0]) == 0.0
    assert float(t2["maneuver_change"][0, 0]) == 0.0
    assert float(step(world2, var2, [1]).terms["maneuver_change"][0, 0]) == 1.0


def test_right_lane_available_on_an_empty_road():
    world, var = make(action_type="maneuver", reward="maneuver_paper")
    place(world, 0, 0, 100.0, 25.0)
    assert float(step(world, var, [0]).terms["right_lane_available"][0, 0]) == 1.0
    world2, var2 = make(action_type="maneuver", reward="maneuver_paper")
    place(world2, 0, 2, 100.0, 25.0)  # rightmost lane
    assert float(step(world2, var2, [0]).terms["right_lane_available"][0, 0]) == 0.0


@pytest.mark.parametrize("frac,expect", [(0.95, 20.0), (0.6, 10.0), (0.3, 0.0)])
def test_carla_exp4_speed_tiers(frac, expect):
    world, var = make(action_type="acc", reward="carla_exp4")
    place(world, 0, 1, 100.0, 30.0 * frac)
    assert float(step(world, var, [[0.0]]).reward[0, 0]) == pytest.approx(expect)


def test_carla_exp5_progress_bonus_and_user_weights():
    world, var = make(action_type="acc", reward="carla_exp5")
    place(world, 0, 1, 100.0, 28.0)  # 2.8 m per step >= 0.9 x 30 m/s x 0.1 s
    res = step(world, var, [[0.0]])
    assert float(res.terms["closer_large"][0, 0]) == 1.0 and float(res.terms["closer_small"][0, 0]) == 0.0
    assert float(res.reward[0, 0]) == pytest.approx(20.0 + 10.0)
    world2, var2 = make(action_type="acc", reward={"speed_ex": 2.0, "alive": 0.5})
    place(world2, 0, 1, 100.0, 15.0)
    assert float(step(world2, var2, [[0.0]]).reward[0, 0]) == pytest.approx(2.0 * 15.0 / 30.0 + 0.5)


def test_carintersect_checkpoint_by_hand():
    world, var = make("intersection", action_type="discrete5", reward="carintersect")
    place(world, 0, 1, 40.0, 10.0)
    st = world.state
    trip = float(st.goal_s[0, 0] - st.start_s[0, 0])
    # Just before the first checkpoint (a tenth of the trip): one step at 10 m/s crosses it.
    st.start_s[0, 0] = 40.0 - trip / 10 + 0.5
    st.goal_s[0, 0] = st.start_s[0, 0] + trip
    res = step(world, var, [0])
    assert float(res.terms["checkpoint"][0, 0]) == 1.0
    assert float(res.reward[0, 0]) == pytest.approx(0.5)
    assert float(step(world, var, [0]).terms["checkpoint"][0, 0]) == 0.0


# ----------------------------------------------------------------------------- KPIs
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
