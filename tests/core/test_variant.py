"""PettingZoo API tests and VectorEnv smoke tests for every action type, observation set and reward preset."""

import numpy as np
import pytest
import torch
from pettingzoo.test import parallel_api_test

import mazone
from mazone.core.rewards.presets import PRESETS
from mazone.envs import highway_v0, intersection_v0

ACTION_TYPES = ["steer_gas_brake", "discrete5", "discrete36", "meta", "acc", "maneuver"]
OBSERVATIONS = ["carintersect", "highway_paper", "bev", "vector+bev"]


@pytest.mark.slow
@pytest.mark.parametrize(
    "mod,action_type",
    [(highway_v0, a) for a in ACTION_TYPES] + [(intersection_v0, "discrete5"), (intersection_v0, "maneuver")],
)
def test_parallel_api_action_types(mod, action_type):
    env = mod.parallel_env(num_learned=2, action_type=action_type, max_steps=50)
    parallel_api_test(env, num_cycles=60)


@pytest.mark.slow
@pytest.mark.parametrize("observation", OBSERVATIONS)
def test_parallel_api_observations(observation):
    env = intersection_v0.parallel_env(num_learned=2, observation=observation, max_steps=40, bev_size=32)
    parallel_api_test(env, num_cycles=60)
    obs, _ = env.reset(seed=1)
    space = env.observation_space(env.agents[0])
    assert all(space.contains(o) for o in obs.values())


@pytest.mark.slow
def test_parallel_api_maneuver_with_bev_and_paper_reward():
    env = highway_v0.parallel_env(
        num_learned=2, action_type="maneuver", observation="vector+bev", reward="maneuver_paper", bev_size=24
    )
    parallel_api_test(env, num_cycles=60)
    obs, infos = env.reset(seed=0)
    o = obs[env.agents[0]]
    assert set(o) == {"observation", "action_mask"}
    assert set(o["observation"]) == {"vector", "bev"}
    assert o["action_mask"].dtype == np.int8 and o["action_mask"][0] == 1
    assert {"speed_ex_cube", "overtaking", "right_lane_available"} <= set(infos[env.agents[0]]["reward_terms"])


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_reward_presets_report_their_terms(preset):
    env = highway_v0.parallel_env(num_learned=2, reward=preset, max_steps=30)
    obs, infos = env.reset(seed=0)
    weighted = {k for k, w in PRESETS[preset].items() if w}
    assert weighted <= set(infos[env.agents[0]]["reward_terms"])
    for _ in range(5):
        obs, rew, term, trunc, infos = env.step({a: env.action_space(a).sample() * 0 for a in env.agents})
    a = next(iter(infos))
    terms = infos[a]["reward_terms"]
    expect = sum(PRESETS[preset].get(k, 0.0) * v for k, v in terms.items())
    assert rew[a] == pytest.approx(expect, rel=1e-4, abs=1e-5)


@pytest.mark.parametrize(
    "action_type,observation",
    [("discrete36", "bev"), ("maneuver", "highway_paper"), ("meta", "vector+bev"), ("acc", "carintersect")],
)
def test_vector_env_variants(action_type, observation):
    venv = mazone.vector_env(
        "highway", num_worlds=3, num_learned=2, action_type=action_type, observation=observation, bev_size=20
    )
    obs = venv.reset(seed=0)
    space = venv.single_observation_space
    first = {k: v[0].numpy() for k, v in obs.items()} if isinstance(obs, dict) else obs[0].numpy()
    assert space.contains(first)
    for _ in range(15):
        if venv.num_actions:
            mask = venv.action_mask()
            a = torch.randint(0, venv.num_actions, (venv.num_envs, 1))
            if mask is not None:
                a = torch.multinomial(mask.float(), 1)
        else:
            a = torch.zeros(venv.num_envs, venv.action_dim)
        obs, rew, term, trunc, info = venv.step(a)
    assert rew.shape == (6,)
    assert set(info["kpis"]) >= {"mean_speed", "path_efficiency", "standing_still", "circling"}
    if action_type == "maneuver":
        assert info["action_mask"].shape == (6, 6) and info["action_mask"].dtype == torch.bool
    else:
        assert info["action_mask"] is None
    assert len(venv.feature_names) == venv.observation_layout[list(venv.observation_layout)[-1]].stop


def test_bad_actions_raise():
    venv = mazone.vector_env("highway", num_worlds=2, num_learned=2, action_type="discrete5")
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="out of range"):
        venv.step(torch.full((4,), 5))
    with pytest.raises(ValueError, match="shape"):
        venv.step(torch.zeros(4, 2, dtype=torch.long))
    with pytest.raises(ValueError, match="integer"):
        venv.step(torch.tensor([0.0, float("nan"), 1.0, 2.0]))
    venv.step(torch.tensor([[0], [1], [2], [4]]))
    env = highway_v0.parallel_env(num_learned=2, action_type="discrete36")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="out of range"):
        env.step({a: 36 for a in env.agents})
    with pytest.raises(ValueError, match="integer"):
        env.step({a: 1.5 for a in env.agents})
    cont = highway_v0.parallel_env(num_learned=2, action_type="steer_gas_brake")
    cont.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        cont.step({a: np.zeros(2) for a in cont.agents})
    with pytest.raises(ValueError, match="NaN"):
        cont.step({a: np.array([0.0, np.nan, 0.0]) for a in cont.agents})


def test_bad_config_values_name_the_key():
    with pytest.raises(ValueError, match="action_type"):
        mazone.vector_env("highway", action_type="discrete7")
    with pytest.raises(ValueError, match="observation"):
        mazone.vector_env("highway", observation="lidar")
    with pytest.raises(ValueError, match="carintersect_features"):
        mazone.vector_env("intersection", carintersect_features=["hull_position", "sonar"])
    with pytest.raises(ValueError, match=r"unknown term.*valid terms"):
        mazone.vector_env("highway", reward={"speed_ex": 1.0, "fun": 2.0})


@pytest.mark.slow
def test_meta_target_speeds_are_configurable_and_validated():
    env = mazone.vector_env("highway", num_worlds=2, num_learned=2, action_type="meta", meta_target_speeds=[10, 15, 20])
    env.reset(seed=0)
    assert env.config.meta_target_speeds == (10.0, 15.0, 20.0)
    raw = env.raw_observation()[:, env.feature_names.index("command_target_speed")]
    assert set(raw.tolist()) <= {10.0, 15.0, 20.0}  # a new car's target: the nearest to its speed
    for _ in range(3):
        env.step(torch.full((4,), 4))  # SLOWER x3: at the slowest target
    assert bool((env.raw_observation()[:, env.feature_names.index("command_target_speed")] == 10.0).all())
    default = mazone.vector_env("highway", num_worlds=1, action_type="meta")
    assert default.variant.actions.speeds.tolist() == [20.0, 25.0, 30.0]  # highway-env's defaults
    for bad in ([20, 10], [15], [0, 200], "fast", [1, float("nan")], [True, 3]):
        with pytest.raises(ValueError, match="meta_target_speeds"):
            mazone.vector_env("highway", meta_target_speeds=bad)
    parallel_api_test(
        highway_v0.parallel_env(num_learned=2, action_type="meta", meta_target_speeds=[5, 15, 25], max_steps=30),
        num_cycles=40,
    )
