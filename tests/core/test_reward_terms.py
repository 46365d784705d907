"""Reward terms and presets on constructed states, computed by hand."""

import pytest
from variant_worlds import make, place, step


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
