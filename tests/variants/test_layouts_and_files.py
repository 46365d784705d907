"""Roundabout and merge layouts, TOML scenario files."""

import pytest
import torch
from pettingzoo.test import parallel_api_test

import mazone
from mazone.envs import from_config, merge_v0, roundabout_v0
from mazone.scenarios.roundabout import TURN_KINDS


@pytest.mark.parametrize("mod,cfg", [(roundabout_v0, {}), (merge_v0, {"action_type": "meta"})])
def test_layout_parallel_api(mod, cfg):
    parallel_api_test(mod.parallel_env(num_learned=2, max_steps=50, **cfg), num_cycles=60)


def test_roundabout_routes_and_right_of_way():
    venv = mazone.vector_env("roundabout", num_worlds=4, num_learned=2)
    routes = venv.world.routes
    # Four exits per entry: right, straight, left, U-turn (route kinds 1, 0, 2, 3).
    assert routes.kind.view(4, 4).tolist() == [[1, 0, 2, 3]] * 4
    assert TURN_KINDS == ("right", "straight", "left", "u_turn")
    # Continuous polylines: no jump between samples larger than the sampling step (+ slack).
    n = (routes.length / routes.ds).long()
    for r in range(routes.num_routes):
        seg = torch.hypot(routes.seg_x[r, : n[r]], routes.seg_y[r, : n[r]])
        assert float(seg.max()) < 1.5 * routes.ds
    (ring,) = venv.world.scenario.rules
    # Route 0 (south entry, first exit) is passed at its merge point by the routes that circulate
    # through the south entry: from the east (U-turn), north (left, U-turn), west (straight, left, U-turn).
    assert torch.isfinite(ring.pass_s[0]).nonzero().flatten().tolist() == [7, 10, 11, 13, 14, 15]
    venv.reset(seed=0)
    events = torch.zeros(5, dtype=torch.long)
    for _ in range(400):
        _, _, _, _, info = venv.step(venv.scripted_actions())
        events += torch.bincount(info["event"], minlength=5)
    assert events[3] >= 4  # arrivals
    assert events[1] == 0 and venv.world.stats["scripted_collisions"] == 0


def test_roundabout_entry_yields_to_a_circulating_car():
    venv = mazone.vector_env("roundabout", num_worlds=1, num_learned=1, num_scripted=2, traffic_density=0.0)
    venv.reset(seed=0)
    w = venv.world
    (ring,) = w.scenario.rules
    st = w.state
    st.alive[:] = False

    def put(slot, route, s, speed):
        pos, head = w.routes.sample(torch.tensor([[route]]), torch.tensor([[s]]))
        st.x[0, slot], st.y[0, slot], st.heading[0, slot] = pos[0, 0, 0], pos[0, 0, 1], head[0, 0]
        st.route[0, slot], st.prev_route[0, slot], st.s[0, slot] = route, route, s
        st.speed[0, slot], st.alive[0, slot] = speed, True

    stop = float(w.routes.stop_s[0])
    put(0, 0, stop - 8.0, 4.0)  # approaching the south entry
    assert not bool(ring.must_yield(st, w.routes, w.params)[0, 0])
    put(1, 13, float(ring.pass_s[0, 13]) - 15.0, 8.0)  # 15 m upstream of its merge point on the ring
    assert bool(ring.must_yield(st, w.routes, w.params)[0, 0])
    st.s[0, 1] = float(ring.pass_s[0, 13]) + 12.0  # already past it
    assert not bool(ring.must_yield(st, w.routes, w.params)[0, 0])
    # A slow car that has just entered the ring upstream (3 m/s, 30 m before the merge point) is
    # judged at its desired speed, not its current one: it accelerates (judged at 3 m/s it looked
    # 13 s away, the entering car committed, and they collided).
    st.s[0, 0], st.speed[0, 0] = stop - 30.0, 9.8
    put(1, 13, float(ring.pass_s[0, 13]) - 30.0, 3.0)
    st.v0[0, 1] = 1.0  # it wants the ring's speed
    assert bool(ring.must_yield(st, w.routes, w.params)[0, 0])
    st.speed[0, 1] = 0.0
    st.s[0, 1] = float(ring.pass_s[0, 13]) - 120.0  # far upstream: no conflict
    assert not bool(ring.must_yield(st, w.routes, w.params)[0, 0])


def test_merge_ramp_joins_the_right_lane():
    venv = mazone.vector_env("merge", num_worlds=4, num_learned=3)
    conf = venv.world.scenario.conflicts
    assert conf.exists[2, 1] and conf.b_has_priority[2, 1] and not conf.b_has_priority[1, 2]
    assert not conf.exists[0].any()
    venv.reset(seed=0)
    events = torch.zeros(5, dtype=torch.long)
    for _ in range(300):
        _, _, _, _, info = venv.step(venv.scripted_actions())
        events += torch.bincount(info["event"], minlength=5)
    assert events[3] >= 6
    assert venv.world.stats["scripted_exited"] > 20


SCENARIO = """
scenario = "roundabout"

[agents]
num_learned = 2
routes = ["left", "u_turn"]

[traffic]
num_scripted = 10
traffic_density = 0.08
behavior_randomization = 0.2

[traffic.params]
politeness = 0.3
comfort_acc_max = 2.5

[variant]
action_type = "discrete36"
observation = "carintersect"
carintersect_features = ["hull_position", "hull_angle", "car_speed", "checkpoint_sensor", "finish_sensor"]
reward = "carla_exp5"
"""


def test_from_config_builds_everything(tmp_path):
    path = tmp_path / "round.toml"
    path.write_text(SCENARIO)
    env = from_config(path, max_steps=40)
    assert env.config.scenario == "roundabout" and env.config.routes == ("left", "u_turn")
    assert env.world.params.politeness == 0.3 and env.world.params.comfort_acc_max == 2.5
    assert env.action_space("learned_0").n == 36
    assert len(env.feature_names) == 2 + 3 + 2 + 2 + 1
    parallel_api_test(env, num_cycles=45)
    venv = mazone.vector_env(str(path), num_worlds=2)
    assert venv.action_type == "discrete36" and venv.num_learned == 2


@pytest.mark.parametrize(
    "text,parts",
    [
        ('scenario = "roundabout"\n[traffic]\nnum_scripted = -1\n', ["round.toml", "'num_scripted'", "[0, 256]"]),
        ('scenario = "roundabout"\n[variant]\naction_type = "steer"\n', ["round.toml", "'action_type'", "'maneuver'"]),
        ('scenario = "roundabout"\n[agents]\nroutes = ["left", "back"]\n', ["round.toml", "'routes'", "'u_turn'"]),
        ('scenario = "roundabout"\n[traffic.params]\nkindness = 1.0\n', ["round.toml", "traffic_params", "politeness"]),
        ('scenario = "roundabout"\nlanes = 3\n', ["round.toml", "'lanes'", "valid keys"]),
        ('scenario = "mars"\n', ["round.toml", "'scenario'", "'merge'"]),
        ('scenario = "merge"\nreward = {speed = 1.0}\n', ["round.toml", "'speed'", "speed_ex_cube"]),
    ],
)
def test_scenario_file_errors_name_file_key_and_values(tmp_path, text, parts):
    path = tmp_path / "round.toml"
    path.write_text(text)
    with pytest.raises(ValueError) as err:
        from_config(path)
    for part in parts:
        assert part in str(err.value)


def test_merge_scripted_traffic_has_no_collisions():
    """Right-lane cars follow a ramp car they yield to (their lane has no stop line to hold at),
    and MOBIL does not change into the right lane along the merge section (it cannot see the
    merging cars): before both, this run had 20-30 scripted collisions."""
    venv = mazone.vector_env("merge", num_worlds=32, num_learned=0)
    venv.reset(seed=1)
    for _ in range(600):  # 32 simulated minutes
        venv.step(torch.zeros(0, 2))
    stats = venv.world.stats
    assert stats["scripted_collisions"] == 0
    assert stats["scripted_exited"] > 500 and stats["lane_changes"] > 50
    # Its controllers look at the 16 nearest cars (10 missed a car standing 90 m ahead in the lane
    # behind the ramp's queue); the other layouts keep 10.
    assert venv.world.nb.idx.shape[0] == 16
    assert mazone.vector_env("highway", num_worlds=2).world.nb.idx.shape[0] == 10
