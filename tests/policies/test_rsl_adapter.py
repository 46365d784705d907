import pytest
import torch
from mazone_fake_venv import FakeVectorEnv

from mazone.policies.rsl_adapter import MazoneVecEnv

torch.set_num_threads(1)


def test_step_semantics_match_the_engine_exactly():
    ref = FakeVectorEnv(num_worlds=8, num_learned=2, max_steps=6)
    ref_obs = ref.reset(seed=3)
    env = MazoneVecEnv(FakeVectorEnv(num_worlds=8, num_learned=2, max_steps=6), seed=3)
    torch.testing.assert_close(env.get_observations()["policy"], ref_obs)
    g = torch.Generator().manual_seed(0)
    saw_timeout = saw_term = False
    for _ in range(25):
        actions = torch.rand(16, 2, generator=g) * 2 - 1
        kept = actions.clone()
        obs, rew, dones, extras = env.step(actions)
        r_obs, r_rew, r_term, r_trunc, r_info = ref.step(actions.clamp(-1, 1))
        assert torch.equal(actions, kept)  # never modified in place
        torch.testing.assert_close(obs["policy"], r_obs)
        torch.testing.assert_close(obs["critic"], r_info["critic_obs"])
        torch.testing.assert_close(obs["critic"][:, :10], r_obs)
        torch.testing.assert_close(rew, r_rew)
        assert torch.equal(dones, r_term | r_trunc)
        assert torch.equal(extras["time_outs"], r_trunc & ~r_term)
        saw_timeout |= bool(r_trunc.any())
        saw_term |= bool(r_term.any())
        expected_len = torch.where(r_term | r_trunc, 0, r_info["episode_length"])
        assert torch.equal(env.episode_length_buf, expected_len)
    assert saw_timeout and saw_term


def test_returned_tensors_are_fresh_and_actions_clamped():
    fake = FakeVectorEnv(num_worlds=2, num_learned=2)
    env = MazoneVecEnv(fake, seed=0)
    first = env.get_observations()
    first["policy"].fill_(7.0)
    assert not torch.equal(env.get_observations()["policy"], first["policy"])
    actions = torch.full((4, 2), 3.0)
    obs, *_ = env.step(actions)
    assert torch.all(fake.step_calls[-1] == 1.0) and torch.all(actions == 3.0)
    obs["policy"].fill_(9.0)
    assert not torch.any(env.get_observations()["policy"] == 9.0)


def test_log_rates_are_per_finished_episode():
    env = MazoneVecEnv(FakeVectorEnv(num_worlds=16, num_learned=2, max_steps=5), seed=1)
    g = torch.Generator().manual_seed(1)
    logged = {"Episode/success_rate": [], "Episode/off_road_rate": [], "Episode/timeout_rate": []}
    for _ in range(30):
        obs, rew, dones, extras = env.step(torch.rand(32, 2, generator=g) * 4 - 2)
        for key in logged:
            logged[key].append(extras["log"][key])
        assert extras["log"]["Episode/length_s"].numel() == int(dones.sum())
        assert set(extras["log"]) >= {
            "Episode/collision_rate",
            "Traffic/mean_speed_mps",
            "Reward/progress",
            "Reward/arrival",
        }
    success = torch.cat(logged["Episode/success_rate"])
    off = torch.cat(logged["Episode/off_road_rate"])
    timeout = torch.cat(logged["Episode/timeout_rate"])
    assert success.numel() > 20
    torch.testing.assert_close(success + off + timeout, torch.ones_like(success))
    assert 0 < float(off.mean()) < 1 and float(timeout.mean()) > 0


def test_state_tensors_survive_inference_mode():
    env = MazoneVecEnv(FakeVectorEnv(num_worlds=2, num_learned=2), seed=0)
    buf = env.episode_length_buf
    with torch.inference_mode():
        env.step(torch.zeros(4, 2))
    assert env.episode_length_buf is buf
    env.episode_length_buf.add_(1)  # would raise if it had become an inference tensor


def test_discrete_one_hot_and_action_mask_group():
    fake = FakeVectorEnv(num_worlds=3, num_learned=2, discrete=True)
    env = MazoneVecEnv(fake, seed=0)
    assert env.num_actions == 5
    obs = env.get_observations()
    assert obs["action_mask"].dtype == torch.bool
    assert torch.equal(obs["action_mask"], fake.action_mask())
    onehot = torch.nn.functional.one_hot(torch.tensor([0, 1, 2, 3, 4, 1]), 5).float()
    obs, *_ = env.step(onehot)
    assert torch.equal(fake.step_calls[-1], torch.tensor([0, 1, 2, 3, 4, 1]))
    assert torch.equal(obs["action_mask"], fake.action_mask())


def test_opponent_rows_are_driven_outside_rsl_rl():
    fake = FakeVectorEnv(num_worlds=5, num_learned=4)
    env = MazoneVecEnv(fake, opponent_fraction=0.25, seed=2)
    assert env.num_opponents == 5 and env.num_envs == 15
    rows = torch.sort(torch.cat([env.train_rows, env.opponent_rows])).values
    assert torch.equal(rows, torch.arange(20))
    seen = {}

    def opponent(obs, mask):
        seen["obs"] = obs.clone()
        return torch.full((obs.shape[0], 2), -0.5)

    env.set_opponent(opponent)
    before = fake.observation()
    actions = torch.full((15, 2), 0.25)
    obs, rew, dones, extras = env.step(actions)
    sent = fake.step_calls[-1]
    assert torch.all(sent[env.train_rows] == 0.25) and torch.all(sent[env.opponent_rows] == -0.5)
    torch.testing.assert_close(seen["obs"], before[env.opponent_rows])
    assert obs["policy"].shape == (15, 10) and rew.shape == (15,) and dones.shape == (15,)
    torch.testing.assert_close(obs["policy"], fake.observation()[env.train_rows])
    env.set_opponent(None)  # scripted controller
    env.step(actions)
    scripted_before = fake.step_calls[-1][env.opponent_rows]
    assert not torch.all(scripted_before == -0.5)


def test_bad_arguments():
    with pytest.raises(ValueError, match="opponent_fraction"):
        MazoneVecEnv(FakeVectorEnv(), opponent_fraction=1.0)
    env = MazoneVecEnv(FakeVectorEnv(num_worlds=2, num_learned=2))
    with pytest.raises(ValueError, match="shape"):
        env.step(torch.zeros(3, 2))
    with pytest.raises(ValueError, match="no opponent rows"):
        env.set_opponent(lambda obs, mask: obs)


def test_scripted_opponents_need_an_action_type_with_scripted_actions():
    import mazone

    venv = mazone.vector_env("highway", num_worlds=3, num_learned=2, max_steps=10, action_type="maneuver")
    env = MazoneVecEnv(venv, opponent_fraction=0.34, seed=0)
    one_hot = torch.nn.functional.one_hot(torch.zeros(env.num_envs, dtype=torch.long), env.num_actions).float()
    with pytest.raises(ValueError, match="call set_opponent\\(policy\\) before step"):
        env.step(one_hot)
    with pytest.raises(ValueError, match="set_opponent\\(None\\) means the scripted controller"):
        env.set_opponent(None)
    env.set_opponent(lambda obs, mask: torch.zeros(obs.shape[0], dtype=torch.long))
    env.step(one_hot)  # with a policy the opponent rows drive
