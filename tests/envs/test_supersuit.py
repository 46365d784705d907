"""mazone.envs.to_supersuit_vec_env: SuperSuit's vector env, and a clear error where it cannot be one."""

import numpy as np
import pytest

pytest.importorskip("supersuit", reason="SuperSuit is not installed")

from mazone.envs import intersection_v0, to_supersuit_vec_env  # noqa: E402


def test_respawning_env_raises_a_clear_error_naming_the_fix():
    """SuperSuit itself fails on the reset with "environment has agent death" (respawn=True names a
    new agent for every car); mazone says what to use instead."""
    env = intersection_v0.parallel_env(num_learned=2, respawn=True)
    with pytest.raises(ValueError, match=r"respawn=False.*mazone\.vector_env"):
        to_supersuit_vec_env(env)


def test_fixed_agent_env_becomes_a_vector_env_of_one_row_per_agent():
    vec = to_supersuit_vec_env(intersection_v0.parallel_env(num_learned=2, max_steps=30), num_vec_envs=2)
    assert vec.num_envs == 4
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (4, vec.observation_space.shape[0])
    for _ in range(40):  # past max_steps: the copies reset on their own
        obs, rewards, terms, truncs, _ = vec.step(np.zeros((4, 2), np.float32))
        assert obs.shape[0] == 4 and np.isfinite(obs).all() and rewards.shape == (4,)
    vec.close()


def test_a_non_mazone_env_is_refused():
    with pytest.raises(ValueError, match="mazone PettingZoo parallel env"):
        to_supersuit_vec_env(object())
