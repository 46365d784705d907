"""The batched front-end: shapes, auto-respawn, fresh tensors, bad input."""

import pytest
import torch

import mazone
from mazone.scenarios.registry import scenario_names


@pytest.mark.slow
@pytest.mark.parametrize("scenario", scenario_names())
def test_shapes_and_respawn(scenario):
    env = mazone.vector_env(scenario, num_worlds=4, num_learned=3, max_steps=40)
    obs = env.reset(seed=0)
    assert obs.shape == (12, env.obs_dim) and obs.dtype == torch.float32
    done_seen = 0
    for _ in range(60):
        act = torch.rand(12, 2) * 2 - 1
        before = act.clone()
        obs2, rew, term, trunc, info = env.step(act)
        assert torch.equal(act, before)  # actions never modified
        assert obs2.data_ptr() != obs.data_ptr()
        assert obs2.abs().max() <= 1.0 and torch.isfinite(obs2).all()
        assert info["critic_obs"].shape == (12, env.critic_obs_dim)
        done = term | trunc
        done_seen += int(done.sum())
        assert (info["event"][done] > 0).all() and (info["event"][~done] == 0).all()
        assert env.world.state.alive[:, :3].all()  # every row holds a live car
        obs = obs2
    assert done_seen >= 12  # max_steps=40 forces every slot to finish at least once


def test_final_observation_and_ids():
    env = mazone.vector_env("intersection", num_worlds=2, num_learned=2, max_steps=5)
    env.reset(seed=0)
    ids0 = env.vehicle_ids().clone()
    for _ in range(5):
        obs, _, term, trunc, info = env.step(torch.zeros(4, 2))
    done = term | trunc
    assert done.all()
    assert not torch.equal(info["final_observation"][done], obs[done])
    assert (env.vehicle_ids() != ids0).all()
    # Off (as in training): not computed, and not given as a stand-in (the new cars' observations).
    off = mazone.vector_env("intersection", num_worlds=2, num_learned=2, max_steps=5, final_observation=False)
    off.reset(seed=0)
    for _ in range(5):
        _, _, term, trunc, info = off.step(torch.zeros(4, 2))
        assert info["final_observation"] is None
    assert (term | trunc).all()


def test_bad_actions():
    env = mazone.vector_env("intersection", num_worlds=2, num_learned=2)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(torch.zeros(4, 2))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(torch.zeros(3, 2))
    with pytest.raises(ValueError, match="NaN"):
        env.step(torch.full((4, 2), float("nan")))
    with pytest.raises(ValueError, match="beyond float32"):  # finite in float64, inf in float32
        env.step(torch.full((4, 2), 1e300, dtype=torch.float64))
    for dtype in (torch.bool, torch.complex64):
        with pytest.raises(ValueError, match="real-valued"):
            env.step(torch.zeros(4, 2, dtype=dtype))
    # Actions that require grad are used as values: the engine's state never joins the graph.
    env.step(torch.zeros(4, 2, requires_grad=True))
    env.step(torch.zeros(4, 2))
    assert not env.world.state.x.requires_grad


def test_scripted_only_traffic_runs():
    env = mazone.vector_env("intersection", num_worlds=3, num_learned=0)
    env.reset(seed=0)
    assert env.num_envs == 0
    for _ in range(10):
        env.step(torch.zeros(0, 2))
    assert env.world.state.alive.any()


@pytest.mark.parametrize("action_type", ["continuous", "meta"])
def test_empty_road_baseline(action_type):
    """Also with the ``meta`` actions' command group appended to the vector (the shipped highway
    policy's observation): the baseline has the observation's size."""
    env = mazone.vector_env("highway", num_worlds=1, num_learned=1, action_type=action_type)
    b = env.baseline_observation("empty_road")
    lay = env.observation_layout
    assert b.shape == (env.obs_dim,)
    assert b[lay["neighbor_0"].start] == -1.0
    raw = env.feature_low + (b.numpy() + 1) / 2 * (env.feature_high - env.feature_low)
    names = env.feature_names
    assert raw[names.index("ego_speed")] == pytest.approx(raw[names.index("ego_speed_limit")]) == pytest.approx(30.0)
    if action_type == "meta":  # the command: the speed limit, no lane change
        assert raw[names.index("command_target_speed")] == pytest.approx(30.0)
        assert raw[names.index("command_lane_change")] == pytest.approx(0.0)
