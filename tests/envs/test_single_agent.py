"""mazone.envs.single_agent: one learned car as a gymnasium.Env."""

import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from mazone.envs import highway_env_v0
from mazone.envs.single_agent import SingleAgentEnv, single_agent


def checked(env):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env, skip_render_check=env.render_mode is None)


@pytest.mark.slow
def test_highway_env_backend_passes_gymnasium_check_env():
    checked(single_agent("highway_env:intersection-v1", duration=3))
    checked(single_agent("highway_env:intersection-v1", duration=3, render_mode="rgb_array"))


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["intersection", "highway"])
def test_mazone_scenarios_pass_gymnasium_check_env(scenario):
    env = single_agent(scenario, max_steps=50)
    checked(env)
    assert env.observation_space.shape == (len(env.parallel.feature_names),)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    done, steps = False, 0
    while not done:
        obs, reward, terminated, truncated, info = env.step(np.array([0.3, 0.0], np.float32))
        done, steps = terminated or truncated, steps + 1
    # The episode ends with the one learned car, whatever ended it.
    assert info["event"] in ("collision", "off_road", "arrived", "timeout")
    assert truncated == (info["event"] == "timeout") and steps <= 50
    assert set(info["reward_terms"])


def test_single_agent_refuses_respawn():
    with pytest.raises(ValueError, match="respawn"):
        single_agent("intersection", respawn=True)


def test_episode_matches_the_parallel_env_it_wraps():
    config = dict(vehicles_count=6, duration=4)
    env = single_agent("highway_env:highway-fast-v0", **config)
    twin = highway_env_v0.parallel_env("highway-fast-v0", num_learned=1, **config)
    obs, info = env.reset(seed=3)
    twin_obs, twin_info = twin.reset(seed=3)
    np.testing.assert_array_equal(obs, twin_obs["learned_0"])
    done, steps = False, 0
    while not done:
        obs, reward, terminated, truncated, info = env.step(3)
        t_obs, t_rew, t_term, t_trunc, t_info = twin.step({"learned_0": 3})
        np.testing.assert_array_equal(obs, t_obs["learned_0"])
        assert (reward, terminated, truncated) == (t_rew["learned_0"], t_term["learned_0"], t_trunc["learned_0"])
        assert info["event"] == t_info["learned_0"]["event"]
        done, steps = terminated or truncated, steps + 1
    assert info["event"] in ("collision", "timeout")
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(3)


@pytest.mark.parametrize(
    ("scenario", "config", "match"),
    [
        ("parking", {}, "scenario must be one of"),
        ("highway_env:intersection-v1", {"num_learned": 2}, "num_learned"),
        ("highway_env:merge-v1", {"durration": 2}, "unknown highway-env config key"),
    ],
)
def test_bad_arguments_raise_value_error(scenario, config, match):
    with pytest.raises(ValueError, match=match):
        single_agent(scenario, **config)


def test_wrapper_rejects_multi_agent_envs():
    with pytest.raises(ValueError, match="exactly one possible agent"):
        SingleAgentEnv(highway_env_v0.parallel_env("intersection-v1", num_learned=2, duration=2))
