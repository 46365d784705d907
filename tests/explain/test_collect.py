import numpy as np
import pytest
import torch
from explain_fake_env import NAMES, FakeVectorEnv, ToyPolicy

from mazone.explain.collect import collect_samples, continuous_groups, rollout

torch.set_num_threads(1)


def test_rollout_keeps_every_tenth_step_per_row():
    env = FakeVectorEnv(num_worlds=4, num_learned=2)
    data = rollout(env, ToyPolicy(), num_samples=40, every=10, seed=3, progress=False)
    assert data["obs"].shape == (40, len(NAMES))
    assert data["neighbor_ids"].shape == (40, 2)
    assert data["action_mask"] is None
    # 8 rows, each sampled once per 10 steps while its car lives: about 10 steps per 8 samples
    assert 40 <= env.steps_taken <= 80
    for r in np.unique(data["row"]):
        steps = np.sort(data["step"][data["row"] == r])
        assert np.all(np.diff(steps) >= 1)
    # rows are not sampled in lockstep (random phase per row)
    assert len(np.unique(data["step"] % 10)) > 1


def test_rollout_row_age_restarts_with_a_new_car():
    class Env(FakeVectorEnv):
        def step(self, actions):
            obs, rew, done, trunc, info = super().step(actions)
            done = torch.full_like(done, self.steps_taken == 5)  # every car finishes at step 4
            return obs, rew, done, trunc, info

    data = rollout(Env(num_worlds=8, num_learned=2), ToyPolicy(), 48, every=10, progress=False)
    checked = 0
    for r in np.unique(data["row"]):
        steps = np.sort(data["step"][data["row"] == r])
        before = steps[steps < 5]
        if before.size:  # kept at age p before the restart, then at age p of the new car
            assert steps[1] - steps[0] == 5
            checked += 1
        assert np.all(np.diff(steps[steps >= 5]) == 10)
    assert checked >= 2


def test_rollout_gives_up_when_cars_never_reach_their_phase():
    class Env(FakeVectorEnv):
        def step(self, actions):
            obs, rew, done, trunc, info = super().step(actions)
            return obs, rew, torch.ones_like(done), trunc, info

    with pytest.raises(RuntimeError, match="collected only"):
        rollout(Env(num_worlds=1, num_learned=1), ToyPolicy(), 5, every=10, seed=1, progress=False, max_steps=50)


def test_collect_continuous_samples():
    env = FakeVectorEnv()
    policy = ToyPolicy()
    s = collect_samples(env, policy, 64, steps=20, seed=1, progress=False)
    assert len(s) == 64 and s.attributions.shape == (64, len(NAMES))
    assert s.group_names == ("brake", "cruise", "accelerate")
    np.testing.assert_array_equal(s.groups, continuous_groups(s.outputs[:, 0]))
    np.testing.assert_allclose(s.target_value, s.outputs[:, 0])
    np.testing.assert_allclose(
        s.raw, env.feature_low + (s.obs + 1) / 2 * (env.feature_high - env.feature_low), rtol=1e-5, atol=1e-4
    )
    assert np.abs(s.delta).max() < 1e-4
    np.testing.assert_array_equal(s.baseline, env.baseline_observation("empty_road").numpy())
    # empty slots carry no object attribution; occupied ones sum their features
    empty = s.neighbor_ids[:, 0] < 0
    assert np.all(s.slot_attributions[empty, 0] == 0)
    np.testing.assert_allclose(s.slot_attributions[~empty, 0], s.attributions[~empty, 4:7].sum(1), rtol=1e-5, atol=1e-7)


def test_collect_discrete_samples_with_mask():
    env = FakeVectorEnv(discrete=True)
    s = collect_samples(env, ToyPolicy(discrete=True), 50, steps=16, seed=0, progress=False)
    assert s.discrete and s.group_names == ("SLOWER", "IDLE", "FASTER")
    assert s.action_mask is not None and s.action_mask.shape == (50, 3)
    np.testing.assert_allclose(s.outputs.sum(1), 1.0, rtol=1e-5)
    # the explained value is the probability of the action taken; masked actions get 0
    np.testing.assert_allclose(s.target_value, s.outputs[np.arange(50), s.groups], rtol=1e-6)
    assert np.all(s.outputs[~s.action_mask] == 0)
    assert np.all(s.action_mask[np.arange(50), s.groups])


def test_scripted_policy_is_refused():
    class Scripted:
        action_type = "scripted"
        actor = None

        def act(self, obs, deterministic=True):
            return torch.zeros(obs.shape[0], 2)

    with pytest.raises(ValueError, match="scripted"):
        collect_samples(FakeVectorEnv(), Scripted(), 8, progress=False)


def test_bad_arguments():
    with pytest.raises(ValueError, match="num_samples"):
        rollout(FakeVectorEnv(), ToyPolicy(), 0)
    with pytest.raises(ValueError, match="every"):
        rollout(FakeVectorEnv(), ToyPolicy(), 5, every=0)
    with pytest.raises(ValueError, match="threshold"):
        continuous_groups(np.zeros(3), threshold=1.5)


class _EngineMLP:
    def __init__(self, obs_dim, num_out, discrete, action_type):
        torch.manual_seed(0)
        self.actor = torch.nn.Sequential(torch.nn.Linear(obs_dim, 32), torch.nn.Tanh(), torch.nn.Linear(32, num_out))
        self.discrete, self.action_type = discrete, action_type

    def act(self, obs, deterministic=True, action_mask=None):
        with torch.no_grad():
            out = self.actor(obs)
        if not self.discrete:
            return torch.tanh(out)
        if action_mask is not None:
            out = out.masked_fill(~action_mask, float("-inf"))
        return out.argmax(-1)


def test_real_engine_maneuver_policy_with_rss_mask():
    import mazone

    env = mazone.vector_env(
        "highway", num_worlds=4, seed=2, final_observation=False, action_type="maneuver", observation="highway_paper"
    )
    policy = _EngineMLP(env.obs_dim, env.num_actions, True, "maneuver")
    s = collect_samples(env, policy, 80, steps=8, every=5, seed=2, progress=False)
    assert s.discrete and s.group_names == env.action_names
    assert s.action_mask is not None and np.all(s.action_mask[np.arange(80), s.groups])
    assert np.all(s.outputs[~s.action_mask] == 0)
    assert np.abs(s.delta).max() < 1e-4
    assert s.slot_attributions.shape == (80, 8)  # object_0..object_7 are the vehicle slots
    assert np.all(s.slot_attributions[s.neighbor_ids < 0] == 0)


def test_real_engine_one_dimensional_continuous_policy():
    import mazone

    env = mazone.vector_env(
        "highway", num_worlds=4, seed=3, final_observation=False, action_type="acc", observation="highway_paper"
    )
    policy = _EngineMLP(env.obs_dim, env.action_dim, False, "acc")
    s = collect_samples(env, policy, 60, steps=8, every=5, seed=3, progress=False)
    assert not s.discrete and s.output_names == ("acceleration",)
    assert s.group_names == ("brake", "cruise", "accelerate")
    assert np.abs(s.attributions).sum(1).min() > 0  # not a constant softmax over one logit
