"""``state()`` / ``state_space``: the global state of the world for a centralised critic."""

import warnings

import numpy as np
import pytest
from pettingzoo.test import state_test

from mazone.envs import highway_v0, intersection_v0
from mazone.envs.driving import STATE_FEATURES


@pytest.mark.parametrize("mod", [intersection_v0, highway_v0])
def test_pettingzoo_state_test_passes_without_warnings(mod):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        state_test(mod.env(), mod.parallel_env(), num_cycles=40)
    assert not [str(w.message) for w in caught if "state" in str(w.message).lower()]


@pytest.mark.parametrize("mod", [intersection_v0, highway_v0])
def test_state_describes_every_vehicle_slot(mod):
    env = mod.parallel_env(num_learned=3)
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    n_f = len(STATE_FEATURES)
    assert env.state_space.shape == (env.world.num_slots * n_f,) == (len(env.state_feature_names),)
    assert env.state_feature_names[:n_f] == tuple(f"slot_0_{f}" for f in STATE_FEATURES)
    aec = mod.env(num_learned=3)
    assert aec.state_feature_names == env.state_feature_names and aec.state_space == env.state_space
    for _ in range(30):
        if not env.agents:
            break
        env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents})
        state = env.state().reshape(env.world.num_slots, n_f)
        assert state.dtype == np.float32 and env.state_space.contains(state.reshape(-1))
        st = env.world.state
        alive = st.alive[0].numpy()
        assert np.array_equal(state[:, 0], np.where(alive, 1.0, -1.0))
        assert not state[~alive, 1:].any()  # empty slots: zeros
        xmin, xmax, ymin, ymax = env.world.observer.extent
        x = (state[alive, 1] + 1) / 2 * (xmax - xmin) + xmin
        inside = (st.x[0].numpy()[alive] > xmin) & (st.x[0].numpy()[alive] < xmax)
        np.testing.assert_allclose(x[inside], st.x[0].numpy()[alive][inside], atol=1e-3)
        np.testing.assert_allclose(state[alive, 3], np.cos(st.heading[0].numpy()[alive]), atol=1e-6)
        learned = st.learned[0].numpy()[alive]
        assert np.array_equal(state[alive, 6], np.where(learned, 1.0, -1.0))
        assert learned.sum() == len(env.agents)


def test_state_is_deterministic_over_an_episode():
    def run():
        env = intersection_v0.parallel_env(max_steps=60)
        env.reset(seed=5)
        rng = np.random.default_rng(5)
        out = [env.state()]
        while env.agents:
            env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents})
            out.append(env.state())
        return np.stack(out)

    first, second = run(), run()
    assert len(first) > 30 and np.array_equal(first, second)


def test_observation_is_the_first_columns_of_the_critic_input_and_fresh_each_step():
    """With the default observation set the observation is a view of the step's critic input (one
    buffer); each step returns new buffers, so a kept observation is not overwritten later."""
    import torch

    import mazone

    env = mazone.vector_env("intersection", num_worlds=2, num_learned=2)
    obs0 = env.reset(seed=0)
    critic0 = env.critic_observation()
    assert torch.equal(obs0, critic0[:, : env.obs_dim]) and critic0.shape[1] == env.critic_obs_dim
    kept = obs0.clone()
    obs, _, _, _, info = env.step(torch.zeros(env.num_envs, 2))
    assert torch.equal(obs, info["critic_obs"][:, : env.obs_dim])
    assert obs.untyped_storage().data_ptr() == info["critic_obs"].untyped_storage().data_ptr()
    assert obs.untyped_storage().data_ptr() != obs0.untyped_storage().data_ptr()
    assert torch.equal(obs0, kept) and torch.equal(env.observation(), obs)
