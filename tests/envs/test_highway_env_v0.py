"""PettingZoo front-end over unmodified highway-env: API tests, parity, determinism, isolation."""

import contextlib
import io
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from highway_env.vehicle.behavior import IDMVehicle
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

from mazone.envs import highway_env_v0

# Small configurations: highway-env steps ~0.25 s for four cars at the intersection.
CONFIGS = {
    "intersection-v1": dict(num_learned=4, duration=4),
    "highway-v0": dict(num_learned=3, vehicles_count=8, duration=4),
}
# Other ids whose layout places several controlled cars (see docs/interop.md).
OTHER_IDS = {
    "highway-fast-v0": dict(num_learned=3, vehicles_count=6, duration=3),
    "intersection-v0": dict(num_learned=2, duration=3),
    "intersection-multi-agent-v1": dict(num_learned=2, duration=3),
    "exit-v0": dict(num_learned=2, vehicles_count=6, duration=3),
    "racetrack-v0": dict(num_learned=2, duration=3),
    "parking-v0": dict(num_learned=2, duration=2),
}


def quiet(fn, *args, **kwargs):
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        return fn(*args, **kwargs)


@pytest.mark.slow
@pytest.mark.parametrize("env_id", sorted(CONFIGS))
def test_parallel_api(env_id):
    quiet(parallel_api_test, highway_env_v0.parallel_env(env_id, **CONFIGS[env_id]), num_cycles=30)


@pytest.mark.slow
@pytest.mark.parametrize("env_id", sorted(CONFIGS))
def test_parallel_seed(env_id):
    quiet(
        parallel_seed_test,
        lambda: highway_env_v0.parallel_env(env_id, **CONFIGS[env_id]),
        num_cycles=30,
    )


@pytest.mark.slow
@pytest.mark.parametrize("env_id", sorted(CONFIGS))
def test_aec_api(env_id):
    quiet(api_test, highway_env_v0.env(env_id, **CONFIGS[env_id]), num_cycles=30)


@pytest.mark.slow
@pytest.mark.parametrize("env_id", sorted(OTHER_IDS))
def test_other_ids_parallel_api(env_id):
    env = highway_env_v0.parallel_env(env_id, **OTHER_IDS[env_id])
    assert len(env.possible_agents) == OTHER_IDS[env_id]["num_learned"]
    quiet(parallel_api_test, env, num_cycles=20)


def random_episode(env, seed):
    """Run a whole episode with seeded random actions; return every step's outputs."""
    rng = np.random.default_rng(seed)
    history = [env.reset(seed=seed)]
    while env.agents:
        space = env.action_space(env.agents[0])
        actions = {
            a: rng.uniform(space.low, space.high).astype(np.float32)
            if isinstance(space, gym.spaces.Box)
            else int(rng.integers(space.n))
            for a in env.agents
        }
        history.append((actions, *env.step(actions)))
    return history


@pytest.mark.slow
def test_whole_episode_is_deterministic():
    make = lambda: highway_env_v0.parallel_env("intersection-v1", num_learned=4, duration=6)  # noqa: E731
    first, second = random_episode(make(), 3), random_episode(make(), 3)
    assert len(first) == len(second) > 2
    assert data_equivalence(first, second)
    other_seed = random_episode(make(), 4)
    assert not data_equivalence(first[0][0], other_seed[0][0])


@pytest.mark.slow
def test_intersection_episode_matches_highway_env_own_per_agent_numbers():
    """Step highway-env's own env beside the wrapper; compare with its info["agents_*"]."""
    wrapped = highway_env_v0.parallel_env("intersection-v1", num_learned=4, duration=10)
    config = dict(wrapped.highway.config)
    plain = gym.make("intersection-v1", config=config).unwrapped
    seed, rng = 1, np.random.default_rng(1)
    obs, _ = wrapped.reset(seed=seed)
    plain_obs, _ = plain.reset(seed=seed)
    for i, agent in enumerate(wrapped.possible_agents):
        np.testing.assert_array_equal(obs[agent], plain_obs[i])
    finished_early, steps = 0, 0
    while wrapped.agents:
        joint = [np.zeros(2, np.float32) for _ in wrapped.possible_agents]  # neutral for finished
        for agent in wrapped.agents:
            joint[wrapped.possible_agents.index(agent)] = rng.uniform(-1, 1, 2).astype(np.float32)
        live = list(wrapped.agents)
        obs, rew, term, trunc, infos = wrapped.step({a: joint[wrapped.possible_agents.index(a)] for a in live})
        plain_obs, _, _, plain_trunc, info = plain.step(tuple(joint))
        steps += 1
        assert set(rew) == set(live)
        for agent in live:
            i = wrapped.possible_agents.index(agent)
            np.testing.assert_array_equal(obs[agent], plain_obs[i])
            assert rew[agent] == pytest.approx(float(info["agents_rewards"][i]))
            assert term[agent] == info["agents_terminated"][i]
            assert trunc[agent] == plain_trunc
            assert infos[agent]["crashed"] == plain.controlled_vehicles[i].crashed
            expected_event = (
                "collision"
                if plain.controlled_vehicles[i].crashed
                else "arrived"
                if term[agent]
                else "timeout"
                if plain_trunc
                else None
            )
            assert infos[agent]["event"] == expected_event
            finished_early += term[agent] and not plain_trunc
    # duration 10 s at policy frequency 1: the episode ends by step 10, at step 10 if it timed out
    assert steps <= 10 and (steps == 10 or not plain_trunc)
    assert finished_early >= 1  # the episode exercises removal of a finished agent


@pytest.mark.slow
def test_highway_v0_gives_every_car_its_own_reward_and_crash():
    """highway-v0 reports car 0 only; the wrapper scores each car as highway-env scores car 0."""
    wrapped = highway_env_v0.parallel_env(
        "highway-v0", num_learned=3, vehicles_count=10, vehicles_density=2, duration=10
    )
    plain = gym.make("highway-v0", config=dict(wrapped.highway.config)).unwrapped
    rng = np.random.default_rng(0)
    wrapped.reset(seed=0)
    plain.reset(seed=0)
    crashes, rewards_differ = 0, False
    while wrapped.agents:
        joint = [1] * 3  # IDLE for finished cars
        for agent in wrapped.agents:
            joint[wrapped.possible_agents.index(agent)] = int(rng.integers(5))
        live = list(wrapped.agents)
        _, rew, term, _, infos = wrapped.step({a: joint[int(a[-1])] for a in live})
        _, plain_reward, _, _, info = plain.step(tuple(joint))
        if "learned_0" in live:
            assert rew["learned_0"] == pytest.approx(plain_reward)
            assert infos["learned_0"]["reward_terms"] == pytest.approx(info["rewards"])
        for agent in live:
            vehicle = plain.controlled_vehicles[int(agent[-1])]
            assert term[agent] == vehicle.crashed
            crashes += term[agent]
        rewards_differ |= len({round(r, 9) for r in rew.values()}) > 1
    assert rewards_differ  # cars are not all given car 0's reward
    assert crashes >= 2


def test_idm_class_attributes_are_shielded():
    defaults = (IDMVehicle.DISTANCE_WANTED, IDMVehicle.COMFORT_ACC_MAX, IDMVehicle.COMFORT_ACC_MIN)
    make_highway = lambda: highway_env_v0.parallel_env(  # noqa: E731
        "highway-fast-v0", num_learned=2, vehicles_count=8, duration=4
    )
    alone = random_episode(make_highway(), 0)

    intersection = highway_env_v0.parallel_env("intersection-v1", num_learned=2, duration=4)
    intersection.reset(seed=0)
    intersection.step({a: np.zeros(2, np.float32) for a in intersection.agents})
    # highway-env's IntersectionEnv would have set 7, 6, -3 process-wide here.
    assert (IDMVehicle.DISTANCE_WANTED, IDMVehicle.COMFORT_ACC_MAX, IDMVehicle.COMFORT_ACC_MIN) == defaults
    beside = random_episode(make_highway(), 0)
    assert data_equivalence(alone, beside)


@pytest.mark.slow
def test_env_keeps_its_own_class_attributes_when_the_process_changes_them():
    make = lambda: highway_env_v0.parallel_env("intersection-v1", num_learned=2, duration=5)  # noqa: E731
    reference = random_episode(make(), 2)
    env = make()
    original = IDMVehicle.COMFORT_ACC_MAX
    rng = np.random.default_rng(2)
    history = [env.reset(seed=2)]
    try:
        IDMVehicle.COMFORT_ACC_MAX = 0.5  # another library reconfigures IDM mid-episode
        while env.agents:
            actions = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
            history.append((actions, *env.step(actions)))
        assert IDMVehicle.COMFORT_ACC_MAX == 0.5
    finally:
        IDMVehicle.COMFORT_ACC_MAX = original
    assert data_equivalence(reference, history)


def test_rgb_array_render_draws_the_scene():
    env = highway_env_v0.parallel_env("intersection-v1", num_learned=2, duration=3, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 1.0  # not a blank (e.g. SDL "dummy") frame
    env.close()


@pytest.mark.parametrize(
    ("env_id", "kwargs", "match"),
    [
        ("intersection-v1", dict(num_learned=5), "num_learned must be >= 1 and <= 4"),
        ("intersection-v1", dict(num_learned=0), "num_learned must be >= 1"),
        ("intersection-v1", dict(num_learned=2.0), "num_learned must be an int"),
        ("parking-v0", dict(num_learned=8), "<= 7"),
        ("merge-v0", dict(num_learned=2), "places 1 controlled car"),
        ("roundabout-v0", dict(num_learned=2), "places 1 controlled car"),
        ("parking-parked-v0", dict(num_learned=2), "not supported"),
        ("CartPole-v1", dict(num_learned=2), "not a highway-env environment"),
        ("no-such-id-v0", dict(num_learned=2), "not a registered"),
        ("intersection-v1", dict(num_learned=2, durration=3), "unknown highway-env config key"),
        ("intersection-v1", dict(num_learned=2, controlled_vehicles=2), "num_learned instead"),
        ("intersection-v1", dict(num_learned=2, render_mode="rgb"), "render_mode"),
    ],
)
def test_bad_arguments_raise_value_error(env_id, kwargs, match):
    with pytest.raises(ValueError, match=match):
        highway_env_v0.parallel_env(env_id, **kwargs)


def test_step_rejects_missing_and_unknown_agents():
    env = highway_env_v0.parallel_env("intersection-v1", num_learned=2, duration=3)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="missing for live agents"):
        env.step({"learned_0": np.zeros(2, np.float32)})
    with pytest.raises(ValueError, match="unknown agents"):
        env.step({a: np.zeros(2, np.float32) for a in [*env.agents, "learned_9"]})


@pytest.mark.slow
@pytest.mark.parametrize(
    ("env_id", "bad", "match"),
    [
        ("intersection-v1", np.zeros(3, np.float32), "must have shape"),
        ("intersection-v1", np.array([np.nan, 0.0], np.float32), "NaN or inf"),
        ("intersection-v1", "x", "must be real numbers"),
        ("intersection-v1", None, "is None"),
        ("highway-fast-v0", 7, "out of range"),
        ("highway-fast-v0", 2.5, "must be one integer"),
        ("highway-fast-v0", np.array([1, 2]), "must be one integer"),
    ],
)
def test_bad_actions_are_value_errors(env_id, bad, match):
    """Checked before highway-env sees them (it took a wrong shape, turned 2.5 into 2, and gave
    KeyError / TypeError for the rest)."""
    env = highway_env_v0.parallel_env(env_id, **(CONFIGS | OTHER_IDS)[env_id])
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    quiet(env.reset, seed=0)
    good = env.action_space(env.agents[0]).sample()
    actions = {a: good for a in env.agents}
    actions[env.agents[0]] = bad
    with pytest.raises(ValueError, match=f"action of learned_0 .*{match}|action of learned_0 {match}"):
        env.step(actions)
    quiet(env.step, {a: good for a in env.agents})  # a refused step leaves the env usable
