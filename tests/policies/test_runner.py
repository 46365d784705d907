import math

import pytest
import torch
from mazone_fake_venv import FakeVectorEnv
from tiny_runs import TINY

from mazone.policies.checkpoint import CheckpointError, read_checkpoint
from mazone.policies.config import TrainConfig
from mazone.policies.loader import load_policy
from mazone.policies.rsl_adapter import MazoneVecEnv
from mazone.policies.runner import LAST, SelfPlayRunner, train

torch.set_num_threads(1)

SMALL = dict(
    num_worlds=8,
    num_learned=2,
    num_steps_per_env=16,
    num_mini_batches=2,
    num_learning_epochs=2,
    encoder_dim=8,
    hidden_dim=16,
    save_interval=2,
)


def _runner(tmp_path, discrete=False, **overrides):
    cfg = TrainConfig(**{**SMALL, **overrides})
    fraction = cfg.opponent_fraction if cfg.opponents == "pool" else 0.0
    fake = FakeVectorEnv(cfg.num_worlds, cfg.num_learned, max_steps=12, discrete=discrete)
    env = MazoneVecEnv(fake, opponent_fraction=fraction, seed=cfg.seed)
    lines = []
    return SelfPlayRunner(env, cfg, tmp_path, log=lines.append), lines


@pytest.mark.parametrize("discrete", [False, True])
def test_smoke_training_has_finite_losses_and_logs(tmp_path, discrete):
    runner, lines = _runner(tmp_path, discrete=discrete)
    runner.learn(3)
    assert len(lines) == 3 and "agent-steps/s" in lines[0] and "success" in lines[0]
    for record in runner.history:
        for key in ("loss_value", "loss_surrogate", "loss_entropy", "agent_steps_per_s"):
            assert math.isfinite(record[key]), key
    assert runner.history[-1]["episodes"] > 0
    assert (tmp_path / LAST).exists() and (tmp_path / "model_000002.pt").exists()
    assert any((tmp_path / "tb").iterdir())
    data = read_checkpoint(tmp_path / LAST, scenario="intersection")
    assert data["iteration"] == 3 and data["mazone_version"]
    assert data["train_config"]["num_worlds"] == 8


def test_log_line_without_finished_episodes_shows_dashes(tmp_path):
    """An iteration in which no episode finished logs "-" for the rates and the return, not nan."""
    runner, lines = _runner(tmp_path, num_steps_per_env=1, num_mini_batches=1)  # one step: nobody finishes
    runner.learn(1)
    assert runner.history[0]["episodes"] == 0
    assert "nan" not in lines[0] and "success      - |" in lines[0] and "return        - |" in lines[0]


def test_resume_continues_exactly(tmp_path):
    full, _ = _runner(tmp_path / "a")
    full.learn(4)
    resumed, _ = _runner(tmp_path / "b")
    resumed.load(tmp_path / "a" / "model_000002.pt")
    assert resumed.iteration == 2
    resumed.learn(2)
    for key, value in full.alg.get_policy().state_dict().items():
        assert torch.equal(value, resumed.alg.get_policy().state_dict()[key]), key
    assert [h["mean_return"] for h in full.history] == [h["mean_return"] for h in resumed.history]
    assert full.history[-1]["loss_value"] == resumed.history[-1]["loss_value"]


def test_same_seed_same_curve(tmp_path):
    a, _ = _runner(tmp_path / "a")
    a.learn(2)
    b, _ = _runner(tmp_path / "b")
    b.learn(2)
    keys = ("mean_return", "loss_value", "loss_surrogate", "learning_rate")
    assert [[h[k] for k in keys] for h in a.history] == [[h[k] for k in keys] for h in b.history]


@pytest.mark.parametrize("discrete", [False, True])
def test_checkpoint_round_trip_gives_identical_actions(tmp_path, discrete):
    runner, _ = _runner(tmp_path, discrete=discrete)
    runner.learn(1)
    runner.export_policy(tmp_path / "policy.pt")
    obs = runner.env.get_observations()
    with torch.inference_mode():
        expected = runner.alg.get_policy()(obs)
    for path in (tmp_path / "policy.pt", tmp_path / LAST):
        policy = load_policy(str(path), "intersection")
        mask = obs["action_mask"] if discrete else None
        actions = policy.act(obs["policy"], action_mask=mask)
        if discrete:
            assert torch.equal(actions, expected.argmax(-1))
        else:
            assert torch.equal(actions, expected)
        raw = policy.actor(obs["policy"])
        assert raw.shape == (16, 5 if discrete else 2)
    small = read_checkpoint(tmp_path / "policy.pt")
    assert "optimizer_state_dict" not in small and small["kind"] == "policy"


def test_opponent_pool_rows_are_not_trained_on(tmp_path):
    runner, _ = _runner(tmp_path, opponents="pool", opponent_fraction=0.25, opponent_resample_interval=1)
    assert runner.env.num_envs == 12 and runner.alg.storage.num_envs == 12
    runner.learn(3)
    assert runner.pool.current in {"model_000000.pt", "model_000002.pt"}
    # the run's last weights are written, but not put into the pool (off the save_interval)
    assert runner.pool.recent == ["model_000000.pt", "model_000002.pt"]
    assert (tmp_path / "model_000003.pt").exists()
    assert runner.env.opponent is not None
    resumed, _ = _runner(tmp_path / "r", opponents="pool", opponent_fraction=0.25, opponent_resample_interval=1)
    resumed.pool.run_dir = tmp_path
    resumed.load(tmp_path / "model_000002.pt")
    assert resumed.pool.recent == ["model_000000.pt", "model_000002.pt"]


def test_bad_checkpoints_give_clear_errors(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_policy(str(tmp_path / "missing.pt"), "intersection")
    runner, _ = _runner(tmp_path)
    runner.export_policy(tmp_path / "policy.pt")
    raw = (tmp_path / "policy.pt").read_bytes()
    (tmp_path / "truncated.pt").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(CheckpointError, match="truncated"):
        load_policy(str(tmp_path / "truncated.pt"), "intersection")
    (tmp_path / "empty.pt").write_bytes(b"")
    with pytest.raises(CheckpointError, match="could not be read"):
        load_policy(str(tmp_path / "empty.pt"), "intersection")
    for name, text in (("text.pt", b"hi"), ("toml.pt", b"a = 1\n")):  # torch's legacy loader: KeyError / IndexError
        (tmp_path / name).write_bytes(text)
        with pytest.raises(CheckpointError, match="could not be read safely"):
            load_policy(str(tmp_path / name), "intersection")
    torch.save({"state_dict": {"w": torch.zeros(2)}}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not a mazone policy checkpoint"):
        load_policy(str(tmp_path / "foreign.pt"), "intersection")

    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    torch.save({"format": "mazone.policy", "x": Evil()}, tmp_path / "evil.pt")
    with pytest.raises(CheckpointError, match="not unpickled"):
        load_policy(str(tmp_path / "evil.pt"), "intersection")
    with pytest.raises(CheckpointError, match="scenario 'intersection'"):
        load_policy(str(tmp_path / "policy.pt"), "highway")
    with pytest.raises(CheckpointError, match="no training state"):
        runner.load(tmp_path / "policy.pt")


def test_a_checkpoint_cannot_name_the_code_that_runs(tmp_path):
    """A plain-data checkpoint (it loads with weights_only=True) whose rsl_cfg names another
    callable (here os:spawnve, which would run a shell command) is refused before anything is
    resolved, for every reader (load_policy, opponents, resume)."""
    from mazone.policies.checkpoint import read_checkpoint as read
    from mazone.policies.loader import pretrained_path

    data = torch.load(pretrained_path("intersection"), weights_only=True)
    marker = tmp_path / "MARKER"
    data["rsl_cfg"]["actor"]["distribution_cfg"] = {
        "class_name": "os:spawnve",
        "file": "/bin/sh",
        "args": ["sh", "-c", f"echo x > {marker}"],
        "env": {},
    }
    torch.save(data, tmp_path / "gadget.pt")
    with pytest.raises(CheckpointError, match="names classes that mazone does not build.*os:spawnve"):
        load_policy(str(tmp_path / "gadget.pt"), "intersection")
    with pytest.raises(CheckpointError, match="os:spawnve"):
        read(tmp_path / "gadget.pt")
    assert not marker.exists()
    data["format_version"] = "abc"
    torch.save(data, tmp_path / "version.pt")
    with pytest.raises(CheckpointError, match="invalid format version"):
        read(tmp_path / "version.pt")


def test_a_bad_opponent_checkpoint_fails_before_anything_runs(tmp_path):
    """Found by an audit: a missing opponent file failed only after the DAgger phase, with the
    bad path stored in last.pt (so neither --resume nor a rerun in the folder could go on)."""
    from mazone.policies.runner import train

    cfg = TrainConfig(**SMALL, opponents="pool", opponent_fraction=0.5, opponent_checkpoints=(tmp_path / "no.pt",))
    assert cfg.opponent_checkpoints == (str(tmp_path / "no.pt"),)  # a Path is stored as a string (TOML, checkpoints)
    with pytest.raises(ValueError, match="does not exist"):
        train(cfg, tmp_path / "run", log=lambda line: None)
    assert not (tmp_path / "run").exists()  # nothing written: no run folder, config or last.pt


def test_every_training_optimizer_is_the_fused_adam_over_its_parameters(tmp_path):
    """PPO's optimizer is rebuilt fused over rsl-rl's actor and critic parameters (in rsl-rl's
    order, with its learning rate); the anchor's and DAgger's are fused too."""
    import itertools

    from mazone.policies.imitation import Dagger
    from mazone.policies.optim import fuse_rsl_optimizer

    runner, _ = _runner(tmp_path, imitation_anchor_updates=2, learning_rate=3e-4)
    alg = runner.alg
    (group,) = alg.optimizer.param_groups
    expected = list(dict.fromkeys(itertools.chain(alg.actor.parameters(), alg.critic.parameters())))
    assert group["fused"] is True and group["lr"] == 3e-4
    assert len(group["params"]) == len(expected) and all(p is q for p, q in zip(group["params"], expected, strict=True))
    assert runner.anchor.optimizer.param_groups[0]["fused"] is True
    assert Dagger(runner).optimizer.param_groups[0]["fused"] is True
    runner.learn(1)  # the fused steps run
    # Anything but a fresh default Adam (another optimizer, other settings, a state) is kept.
    params = [torch.nn.Parameter(torch.zeros(3))]
    for opt in (torch.optim.SGD(params, lr=0.1), torch.optim.Adam(params, lr=0.1, weight_decay=0.01)):
        assert fuse_rsl_optimizer(opt) is opt
    assert fuse_rsl_optimizer(torch.optim.Adam(params, lr=0.1)).param_groups[0]["fused"] is True
    complex_params = [torch.nn.Parameter(torch.zeros(2, dtype=torch.complex64))]
    assert not fuse_rsl_optimizer(torch.optim.Adam(complex_params, lr=0.1)).param_groups[0]["fused"]


def test_history_json_is_strict_json():
    """An iteration in which no episode ended has NaN figures in memory: null in the file."""
    import json
    import math

    from mazone.policies.runner import _history_json

    text = _history_json([{"iteration": 1, "mean_return": math.nan, "loss": 0.5, "n": 3}])

    def refuse(token):
        raise AssertionError(token)

    assert json.loads(text, parse_constant=refuse) == [{"iteration": 1, "mean_return": None, "loss": 0.5, "n": 3}]


@pytest.mark.slow
def test_pool_run_extended_by_resume_draws_what_an_unbroken_run_draws(tmp_path):
    """A run that ends at iteration 3 (off the save_interval 2) and is continued to 5 has the
    unbroken run's pool and weights (its end-of-run snapshot once entered the pool)."""
    kw = dict(opponents="pool", opponent_fraction=0.25, opponent_resample_interval=1)
    full, _ = _runner(tmp_path / "a", **kw)
    full.learn(5)
    split, _ = _runner(tmp_path / "b", **kw)
    split.learn(3)
    resumed, _ = _runner(tmp_path / "b", **kw)
    resumed.load(tmp_path / "b" / LAST)
    resumed.learn(2)
    assert resumed.pool.recent == full.pool.recent and resumed.pool.current == full.pool.current
    for key, value in full.alg.get_policy().state_dict().items():
        assert torch.equal(value, resumed.alg.get_policy().state_dict()[key]), key


def test_first_opponent_is_the_policy_after_the_imitation_phase(tmp_path, monkeypatch):
    """The pool's first snapshot is taken after DAgger (before, the opponents were the untrained
    network until the first save_interval)."""
    runner, _ = _runner(tmp_path, opponents="pool", opponent_fraction=0.25, save_interval=25, imitation_iterations=1)
    after = {}

    def imitate():  # stands in for DAgger: moves the weights
        with torch.no_grad():
            for p in runner.alg.get_policy().parameters():
                p.add_(0.5)
        after.update({k: v.clone() for k, v in runner.alg.get_policy().state_dict().items()})

    monkeypatch.setattr(runner, "_imitate", imitate)
    runner.learn(1)
    first = read_checkpoint(tmp_path / "model_000000.pt")["actor_state_dict"]
    assert after and set(first) == set(after)
    assert all(torch.equal(first[k], v) for k, v in after.items())


def test_record_every_writes_readable_recordings(tmp_path):
    """``mazone train --record-every N`` writes one Rerun recording every N iterations."""
    from rerun.chunk import RrdReader

    lines = []
    train(TrainConfig(**TINY, iterations=2, record_every=1, record_steps=5), tmp_path, log=lines.append)
    recs = sorted((tmp_path / "recordings").glob("*.rrd"))
    assert [p.name for p in recs] == ["iter_1.rrd", "iter_2.rrd"]
    assert not list((tmp_path / "recordings").glob(".*"))  # no temporary policy files left
    paths = {chunk.entity_path for chunk in RrdReader(str(recs[-1])).store().stream()}
    assert "/world/vehicles/learned" in paths and "/world/road/centers" in paths
    assert any("recorded" in line for line in lines)


def test_same_seed_same_checkpoint_on_the_engine(tmp_path):
    """Two 2-iteration runs on the real engine with one seed end with identical weights (and a
    third with another seed does not)."""
    weights = []
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        train(TrainConfig(**TINY, iterations=2, seed=seed), tmp_path / name, log=lambda line: None)
        weights.append(read_checkpoint(tmp_path / name / "policy.pt")["actor_state_dict"])
    assert weights[0].keys() == weights[1].keys()
    assert all(torch.equal(v, weights[1][k]) for k, v in weights[0].items())
    assert not all(torch.equal(v, weights[2][k]) for k, v in weights[0].items())
