"""SuperSuit black death + vec env + SB3 PPO over mazone's fixed-agent PettingZoo env."""

import importlib.util
import pathlib
import sys
import warnings

import numpy as np
import pytest
import torch

pytest.importorskip("stable_baselines3", reason="stable-baselines3 is not installed")
from stable_baselines3 import PPO  # noqa: E402

EXAMPLE = pathlib.Path(__file__).parents[2] / "examples" / "sb3_supersuit_ppo.py"


@pytest.fixture(scope="module")
def example():
    spec = importlib.util.spec_from_file_location("sb3_supersuit_ppo", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_rows_are_fixed_agents_and_finished_cars_get_black_death(example):
    args = example.Args(backend="mazone", num_learned=3, num_vec_envs=2, seed=0)
    vec = example.make_vec_env(args)
    assert vec.num_envs == 6
    obs = vec.reset()
    assert obs.shape == (6, vec.observation_space.shape[0])
    rng = np.random.default_rng(0)
    finished = np.zeros(6, bool)
    saw_black_death = saw_reset = False
    for _ in range(400):
        actions = rng.uniform(-1, 1, (6, 2)).astype(np.float32)
        obs, rewards, dones, infos = vec.step(actions)
        dones = dones.astype(bool)  # SuperSuit returns 0/1 integers
        zero = (obs == 0).all(axis=1)
        for world in range(2):
            rows = slice(3 * world, 3 * world + 3)
            if dones[rows].any():
                # The copy resets only when all its cars are done, all rows at once.
                assert dones[rows].all()
                assert not zero[rows].any()
                finished[rows] = False
                saw_reset = True
        dead = finished & ~dones
        assert zero[dead].all() and (rewards[dead] == 0).all()
        saw_black_death |= dead.any()
        finished |= np.array([info.get("event") is not None for info in infos])
        if saw_black_death and saw_reset:
            break
    vec.close()
    assert saw_black_death and saw_reset


@pytest.mark.slow
def test_sb3_ppo_trains_a_few_thousand_steps(example, tmp_path):
    torch.set_num_threads(1)
    args = example.Args(
        backend="mazone",
        num_learned=4,
        num_vec_envs=4,
        timesteps=4096,
        n_steps=64,
        batch_size=256,
        seed=0,
    )
    model = example.build_model(args)
    before = [p.detach().clone() for p in model.policy.parameters()]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model, summary = example.train(args, model)
    assert summary["rows"] == 16
    assert model.num_timesteps >= 4096
    assert len(model.ep_info_buffer) > 0  # whole episodes went through black death and reset
    after = list(model.policy.parameters())
    assert any(not torch.equal(a, b) for a, b in zip(before, after, strict=True))

    path = tmp_path / "ppo.zip"
    example.save_atomically(model, str(path))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ppo.zip"]
    loaded = PPO.load(path, device="cpu")
    probe = np.random.default_rng(1).uniform(-1, 1, (8, model.observation_space.shape[0]))
    np.testing.assert_allclose(
        loaded.predict(probe.astype(np.float32), deterministic=True)[0],
        model.predict(probe.astype(np.float32), deterministic=True)[0],
    )
