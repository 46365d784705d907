"""The policies stack on the real engine (mazone.vector_env and the PettingZoo envs), kept small."""

import math

import pytest
import torch
from tiny_runs import TINY

import mazone
from mazone.policies.config import TrainConfig
from mazone.policies.eval import evaluate, evaluate_vector
from mazone.policies.loader import load_policy
from mazone.policies.rsl_adapter import MazoneVecEnv
from mazone.policies.runner import train

torch.set_num_threads(1)


def test_adapter_matches_the_vector_env():
    ref = mazone.vector_env("intersection", num_worlds=3, num_learned=2, max_steps=15)
    ref_obs = ref.reset(seed=5)
    env = MazoneVecEnv(mazone.vector_env("intersection", num_worlds=3, num_learned=2, max_steps=15), seed=5)
    torch.testing.assert_close(env.get_observations()["policy"], ref_obs)
    g = torch.Generator().manual_seed(0)
    truncations = 0
    for _ in range(20):
        actions = torch.rand(6, 2, generator=g) * 2.4 - 1.2
        obs, rew, dones, extras = env.step(actions)
        r_obs, r_rew, r_term, r_trunc, r_info = ref.step(actions.clamp(-1, 1))
        torch.testing.assert_close(obs["policy"], r_obs)
        torch.testing.assert_close(obs["critic"], r_info["critic_obs"])
        torch.testing.assert_close(rew, r_rew)
        assert torch.equal(dones, r_term | r_trunc)
        assert torch.equal(extras["time_outs"], r_trunc & ~r_term)
        assert set(extras["log"]) >= {f"Reward/{k}" for k in ref.reward_weights}
        truncations += int(r_trunc.sum())
    assert truncations > 0


@pytest.mark.slow
def test_training_smoke_resume_and_eval(tmp_path):
    lines = []
    runner = train(TrainConfig(**TINY, iterations=2), tmp_path, log=lines.append)
    assert len(lines) == 2
    for record in runner.history:
        assert all(math.isfinite(record[k]) for k in ("loss_value", "loss_surrogate"))
    with pytest.raises(ValueError, match="has done 2 iterations already"):  # silently nothing before (audit)
        train(None, tmp_path, resume=True, iterations=1, log=lines.append)
    resumed = train(None, tmp_path, resume=True, iterations=3, log=lines.append)
    assert resumed.iteration == 3 and len(resumed.history) == 3
    losses = lambda hist: [(h["loss_value"], h["loss_surrogate"]) for h in hist]  # noqa: E731
    assert losses(resumed.history[:2]) == losses(runner.history)  # the saved run, continued
    policy = load_policy(str(tmp_path / "policy.pt"), "intersection")
    assert policy.action_type == "continuous" and policy.actor is not None
    result = evaluate(policy, "intersection", episodes=4, seed=0, num_learned=2)
    assert result["episodes"] == 4 and len(result["per_episode"]) == 4
    rates = sum(result[f"{k}_rate"] for k in ("success", "collision", "off_road", "timeout"))
    assert rates == pytest.approx(1.0)
    again = evaluate(policy, "intersection", episodes=4, seed=0, num_learned=2)
    assert again["per_episode"] == result["per_episode"]  # fixed seeds: identical
    pool = evaluate(
        policy,
        "intersection",
        episodes=4,
        seed=0,
        num_learned=2,
        opponents=[policy],
        opponent_fraction=0.5,
    )
    assert pool["episodes"] == 4


@pytest.mark.slow
def test_compiled_training_engine_resumes_exactly(tmp_path):
    """``compile``: the training worlds run the compiled engine (not the env config that
    evaluation reads), and a resumed run continues the saved one exactly."""
    from mazone.policies.eval import policy_env_config

    cfg = TrainConfig(**TINY, iterations=3, compile=True)
    full = train(cfg, tmp_path / "a", log=lambda line: None)
    assert full.env.venv.world.cfg.compile and full.train_config.compile
    train(cfg.replace(iterations=2), tmp_path / "b", log=lambda line: None)
    resumed = train(None, tmp_path / "b", resume=True, iterations=3, log=lambda line: None)
    assert resumed.env.venv.world.cfg.compile
    keys = ("loss_value", "loss_surrogate", "episodes")  # (mean_return is nan without finished episodes)
    assert [[h[k] for k in keys] for h in resumed.history] == [[h[k] for k in keys] for h in full.history]
    for key, value in full.alg.get_policy().state_dict().items():
        assert torch.equal(value, resumed.alg.get_policy().state_dict()[key]), key
    policy = load_policy(str(tmp_path / "a" / "policy.pt"), "intersection")
    assert "compile" not in policy_env_config(policy)  # evaluation of the checkpoint stays eager
    assert "compile" not in policy.checkpoint["env_config"]
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        full.learn(1)
    assert any(e.name.startswith("Torch-Compiled Region") for e in prof.events())  # it ran compiled
    # A resumed run may switch the engine (its state does not depend on it).
    lines = []
    eager = train(None, tmp_path / "b", resume=True, iterations=4, log=lines.append, compile=False)
    assert not eager.env.venv.world.cfg.compile and "runs eagerly from here on" in lines[0]
    with pytest.raises(ValueError, match="compile= is for resume"):
        train(cfg, tmp_path / "c", compile=False)


@pytest.mark.slow
def test_a_failing_compiler_is_a_clear_error(tmp_path):
    """Without a working C++ compiler the compiled default fails when the engine is built, with a
    message that names the way out (no traceback)."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "CXX": str(tmp_path / "no-such-compiler"), "TORCHINDUCTOR_CACHE_DIR": str(tmp_path / "c")}
    argv = [sys.executable, "-m", "mazone", "train", "--out", str(tmp_path / "run"), "--num-worlds", "2"]
    argv += ["--num-learned", "1", "--iterations", "1", "--imitation-iterations", "0", "--threads", "1"]
    proc = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "mazone train: error: compile=True: torch.compile could not build the engine" in proc.stderr
    assert "--no-compile" in proc.stderr and "Traceback" not in proc.stderr


def test_vector_eval_backend_is_fixed_by_its_seed():
    policy = load_policy("scripted", "intersection")
    a = evaluate_vector(policy, "intersection", episodes=6, seed=1, num_learned=2, env_config={"max_steps": 40})
    b = evaluate_vector(policy, "intersection", episodes=6, seed=1, num_learned=2, env_config={"max_steps": 40})
    assert a["episodes"] == 6 and a["per_episode"] == b["per_episode"]
    assert all(r["steps"] <= 40 for r in a["per_episode"])


def test_meta_actions_train_and_evaluate_through_both_backends(tmp_path):
    cfg = TrainConfig(**{**TINY, "env": {"max_steps": 30, "action_type": "meta"}}, scenario="highway", iterations=1)
    runner = train(cfg, tmp_path, log=lambda line: None)
    assert runner.env.discrete and runner.env.num_actions == 5
    policy = load_policy(str(tmp_path / "policy.pt"), "highway")
    assert policy.discrete and policy.action_type == "meta"
    obs = runner.env.get_observations()
    actions = policy.act(obs["policy"], action_mask=obs["action_mask"])
    assert actions.dtype == torch.long and actions.shape == (8,)
    for run in (evaluate, evaluate_vector):
        result = run(policy, "highway", episodes=2, seed=0, num_learned=2)
        assert result["episodes"] == 2


def test_loading_another_scenarios_training_checkpoint_is_refused(tmp_path):
    from mazone.policies.checkpoint import CheckpointError
    from mazone.policies.runner import SelfPlayRunner, make_env

    train(TrainConfig(**TINY, iterations=1), tmp_path, log=lambda line: None)
    cfg = TrainConfig(**TINY, scenario="highway", iterations=1)
    runner = SelfPlayRunner(make_env(cfg), cfg, out_dir=None)
    with pytest.raises(CheckpointError, match="trained on scenario 'intersection', not 'highway'"):
        runner.load(tmp_path / "last.pt")


@pytest.mark.slow
def test_pettingzoo_eval_mean_speed_is_over_the_kept_trips():
    """Trips that finish beyond ``episodes`` are dropped from every figure, the speed included."""
    policy = load_policy("scripted", "intersection")
    result = evaluate(policy, "intersection", episodes=3, seed=0, num_learned=2)
    trips = result["per_episode"]
    assert len(trips) == 3
    expected = sum(t["mean_speed_mps"] * t["steps"] for t in trips) / sum(t["steps"] for t in trips)
    assert result["mean_speed_mps"] == pytest.approx(expected, rel=1e-12)
