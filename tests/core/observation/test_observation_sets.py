"""Observation sets on constructed states: raster content, paper features and their raw values."""

import math

import pytest
import torch
from variant_worlds import make, place

from mazone.core.observation.bev import BEV_EGO_ROW


def _obs(var):
    obs, raw, critic, _ = var.observe()
    return obs, raw, critic


def test_bev_raster_shows_ego_road_route_and_a_car_ahead():
    world, var = make(observation="bev", bev_size=40, bev_resolution=1.0)
    place(world, 0, 1, 100.0, 20.0)
    place(world, 1, 1, 115.0, 20.0)  # 15 m ahead in the same lane
    img = _obs(var)[0][0, 0]
    assert img.shape == (4, 40, 40)
    ego_row, mid = int(BEV_EGO_ROW * 40), 20
    road, route, cars, ego = img
    assert ego[ego_row - 2 : ego_row + 2, mid - 1 : mid + 1].min() == 1.0 and ego.sum() == pytest.approx(10.0, abs=4)
    assert road[ego_row, mid] > 0.99 and road[:, mid - 5 : mid + 5].mean() > 0.95  # 3 lanes of 4 m
    assert road[:, 0].max() == 0.0  # 20 m to the left of the centre lane: off the road
    assert route[:ego_row, mid].sum() >= ego_row - 1  # centreline straight ahead
    ahead = cars[ego_row - 15 - 3 : ego_row - 15 + 3, mid - 1 : mid + 1]
    assert ahead.min() == 1.0 and cars[ego_row:].max() == 0.0


def test_bev_rotates_with_the_ego():
    world, var = make(observation="bev", bev_size=40)
    place(world, 0, 1, 100.0, 10.0)
    place(world, 1, 2, 100.0, 10.0)  # alongside on the right
    img = _obs(var)[0][0, 0]
    ego_row, mid = int(BEV_EGO_ROW * 40), 20
    assert img[2, ego_row - 1 : ego_row + 1, mid + 3 : mid + 5].min() == 1.0  # drawn to the right
    world.state.heading[0, 0] += math.pi / 2  # turn the ego to the right: the car is now ahead of it
    img = _obs(var)[0][0, 0]
    assert img[2, ego_row - 5 : ego_row - 3, mid - 1 : mid + 1].min() == 1.0
    assert img[2, :, mid + 3 :].max() == 0.0


def test_vector_bev_dict_and_critic():
    world, var = make(observation="vector+bev", bev_size=24)
    place(world, 0, 1, 100.0, 20.0)
    obs, raw, critic = _obs(var)
    assert set(obs) == {"vector", "bev"} and obs["vector"].shape[-1] == world.spec.size
    assert obs["bev"].shape == (1, 1, 4, 24, 24) and critic.shape[-1] == len(world.spec.critic_names)


def test_highway_paper_features_raw_and_normalised():
    world, var = make(action_type="maneuver", observation="highway_paper", num_neighbors=2)
    place(world, 0, 1, 100.0, 24.0)
    place(world, 1, 0, 130.0, 20.0)  # left lane, 30 m ahead
    obs, raw, _ = _obs(var)
    names = var.obs_set.spec.names
    r = dict(zip(names, raw[0, 0].tolist(), strict=True))
    assert r["ego_vel_s"] == pytest.approx(24.0) and r["ego_vel_s_limit_exec"] == pytest.approx(0.8)
    # RSS: 25 m bumper gap to a car 4 m/s slower on the left is unsafe (needs 65 m); the right is empty.
    assert r["ego_safe_right"] == 1.0 and r["ego_safe_left"] == 0.0
    assert r["object_0_presence"] == 1.0 and r["object_0_pos_s"] == pytest.approx(30.0, abs=1e-3)
    assert r["object_0_pos_d"] == pytest.approx(-4.0, abs=1e-3) and r["object_0_vel_s"] == pytest.approx(-4.0)
    assert r["object_1_presence"] == 0.0
    # Lane markers of the middle lane of three: edge, dashed, dashed, edge at -6, -2, 2, 6 m.
    assert [r[f"marker_{m}_type"] for m in range(4)] == [2.0, 1.0, 1.0, 2.0]
    assert [r[f"marker_{m}_lateral"] for m in range(4)] == pytest.approx([-6.0, -2.0, 2.0, 6.0], abs=1e-3)
    o = dict(zip(names, obs[0, 0].tolist(), strict=True))
    assert o["object_1_presence"] == -1.0 and o["object_1_pos_s"] == 0.0
    lo, hi = var.obs_set.spec.low, var.obs_set.spec.high
    k = names.index("ego_vel_s")
    assert o["ego_vel_s"] == pytest.approx(2 * (24.0 - lo[k]) / (hi[k] - lo[k]) - 1, abs=1e-6)
    assert var.obs_set.spec.layout["object_0"] == slice(10, 20)


def test_carintersect_features():
    world, var = make(
        "intersection",
        observation="carintersect",
        carintersect_features=["hull_position", "hull_angle", "car_radar_1", "track_sensor", "time"],
    )
    place(world, 0, 1, 40.0, 8.0)
    world.state.age[0, 0] = 3
    obs, raw, _ = _obs(var)
    names = var.obs_set.spec.names
    r = dict(zip(names, raw[0, 0].tolist(), strict=True))
    st = world.state
    assert r["hull_x"] == pytest.approx(float(st.x[0, 0])) and r["hull_y"] == pytest.approx(float(st.y[0, 0]))
    h = float(st.heading[0, 0])
    assert (r["hull_angle"], r["hull_angle_sin"], r["hull_angle_cos"]) == pytest.approx((h, math.sin(h), math.cos(h)))
    assert r["car_radar_1_0_present"] == 0.0 and r["track_sensor"] == 1.0
    assert (r["time_sin_t"], r["time_sin_2t"], r["time_sin_3t"]) == pytest.approx(
        (math.sin(3), math.sin(6), math.sin(9)), abs=1e-6
    )
    assert list(var.obs_set.spec.layout) == ["hull_position", "hull_angle", "car_radar_1", "track_sensor", "time"]
    world.state.lateral[0, 0] = 1.9  # wheels over the lane edge
    assert dict(zip(names, _obs(var)[1][0, 0].tolist(), strict=True))["track_sensor"] == 0.0


def test_observation_sets_are_batched_over_worlds():
    import mazone

    venv = mazone.vector_env("highway", num_worlds=3, num_learned=2, observation="highway_paper")
    venv.reset(seed=0)
    raw = venv.raw_observation()
    obs = venv.observation()
    assert raw.shape == obs.shape == (6, len(venv.feature_names))
    assert torch.isfinite(raw).all() and obs.abs().max() <= 1.0


@pytest.mark.parametrize("observation", ["default", "highway_paper", "vector+bev"])
def test_meta_actions_show_their_command_state(observation):
    """``meta``: FASTER / SLOWER / LANE_* act on a target speed and lane the observation must show
    (the ``"command"`` group, last); stateless action types have no such group."""
    import mazone

    kw = {"bev_size": 16} if "bev" in observation else {}
    env = mazone.vector_env("highway", num_worlds=2, num_learned=2, action_type="meta", observation=observation, **kw)
    env.reset(seed=0)
    names = env.feature_names
    assert env.observation_layout["command"] == slice(len(names) - 2, len(names))
    assert names[-2:] == ("command_target_speed", "command_lane_change")
    speeds = env.variant.actions.speeds
    start = env.raw_observation()[:, -2].clone()
    assert set(start.tolist()) <= set(speeds.tolist())
    ids = env.vehicle_ids()
    obs, *_ = env.step(torch.full((4,), 3))  # FASTER
    raw = env.raw_observation()
    assert torch.equal(env.vehicle_ids(), ids)  # no car finished in its first step
    expect = torch.tensor([speeds[min(int((speeds == s).nonzero()) + 1, len(speeds) - 1)] for s in start])
    assert torch.equal(raw[:, -2], expect)
    vec = obs["vector"] if isinstance(obs, dict) else obs
    lo, hi = 0.0, float(speeds.max())
    assert torch.allclose(vec[:, -2], 2 * (expect - lo) / (hi - lo) - 1)
    env.step(torch.full((4,), 0))  # LANE_LEFT: rows with a lane on the left start a change
    change = env.raw_observation()[:, -1]
    has_left = env.raw_observation()[:, names.index("road_lane_left")] if "road_lane_left" in names else None
    assert set(change.tolist()) <= {-1.0, 0.0} and (change == -1).any()
    if has_left is not None:
        assert bool((change[has_left == 0] == 0).all())
    plain = mazone.vector_env("highway", num_worlds=1, num_learned=1, observation=observation, **kw)
    assert "command" not in plain.observation_layout
    image = mazone.vector_env("highway", num_worlds=1, action_type="meta", observation="bev", bev_size=16)
    assert "command" not in image.observation_layout  # the raster alone has no vector part
