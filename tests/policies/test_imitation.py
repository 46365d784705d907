"""DAgger warm start (mazone.policies.imitation) on the real engine."""

import json
import math

import numpy as np
import pytest
import torch

from mazone.policies.checkpoint import CheckpointError, read_checkpoint
from mazone.policies.config import TrainConfig
from mazone.policies.imitation import RESET_SEED_OFFSET, _bc_loss, _gae_returns, class_weights, dagger
from mazone.policies.runner import LAST, SelfPlayRunner, make_env, train

torch.set_num_threads(1)

TINY = dict(
    num_worlds=6,
    num_learned=2,
    num_steps_per_env=12,
    num_mini_batches=2,
    num_learning_epochs=1,
    encoder_dim=8,
    hidden_dim=16,
    imitation_updates=40,
    imitation_batch_size=128,
    obs_normalization=True,
)


def test_gae_returns_match_a_per_row_reference():
    g = torch.Generator().manual_seed(0)
    t_n, n = 7, 5
    rewards = torch.randn(t_n, n, generator=g)
    dones = (torch.rand(t_n, n, generator=g) < 0.25).float()
    values = torch.randn(t_n, n, generator=g)
    last = torch.randn(n, generator=g)
    gamma, lam = 0.9, 0.8
    got = _gae_returns(rewards, dones, values, last, gamma, lam).numpy()
    r, d, v, lv = rewards.numpy(), dones.numpy(), values.numpy(), last.numpy()
    for i in range(n):
        adv = 0.0
        for t in reversed(range(t_n)):
            nxt = lv[i] if t == t_n - 1 else v[t + 1, i]
            delta = r[t, i] + gamma * nxt * (1 - d[t, i]) - v[t, i]
            adv = delta + gamma * lam * (1 - d[t, i]) * adv
            assert got[t, i] == pytest.approx(adv + v[t, i], abs=1e-5)


def _expert_gap(runner, states, labels):
    with torch.no_grad():
        return float((runner.alg.actor(states) - labels).pow(2).sum(-1).mean())


def test_dagger_moves_the_actor_to_the_scripted_expert():
    cfg = TrainConfig(**TINY, imitation_iterations=3)
    env = make_env(cfg)
    runner = SelfPlayRunner(env, cfg, None, log=lambda _: None)
    runner.alg.train_mode()
    states = env.get_observations().clone()
    labels = env.venv.scripted_actions().clone()
    before = _expert_gap(runner, states, labels)
    lines = []
    records = dagger(runner, log=lines.append)
    after = _expert_gap(runner, states, labels)
    assert len(records) == 3 and len(lines) == 3
    assert records[0]["expert_drives"] == 1.0 and records[1]["expert_drives"] == 0.0
    assert all(math.isfinite(r["bc_loss"]) and math.isfinite(r["value_loss"]) for r in records)
    assert after < 0.5 * before, (before, after)
    # The labels really are the scripted controller's commands, inside the action space.
    assert labels.shape == (env.num_envs, 2) and float(labels.abs().max()) <= 1.0


def test_dagger_refuses_action_types_without_an_expert():
    cfg = TrainConfig(
        **{**TINY, "num_worlds": 2}, imitation_iterations=1, scenario="highway", env={"action_type": "maneuver"}
    )
    runner = SelfPlayRunner(make_env(cfg), cfg, None, log=lambda _: None)
    with pytest.raises(ValueError, match="maneuver"):
        dagger(runner)


@pytest.mark.slow
def test_dagger_on_meta_actions_learns_the_expert_labels():
    cfg = TrainConfig(**TINY, imitation_iterations=3, scenario="highway", env={"action_type": "meta"})
    env = make_env(cfg)
    runner = SelfPlayRunner(env, cfg, None, log=lambda _: None)
    runner.alg.train_mode()
    records = dagger(runner, log=lambda _: None)
    assert records[0]["bc_loss"] > records[-1]["bc_loss"] and all(math.isfinite(r["bc_loss"]) for r in records)


def test_class_weights_balance_rare_expert_actions():
    labels = torch.tensor([1] * 90 + [0] * 2 + [3] * 8)
    assert class_weights(labels, 5, 0.0) is None
    assert class_weights(torch.rand(4, 2), 5, 1.0) is None  # continuous labels: plain regression
    w = class_weights(labels, 5, 1.0)
    # Inverse frequency: every occurring class carries the same total weight; absent classes none.
    totals = w * torch.bincount(labels, minlength=5)
    assert torch.allclose(totals[[0, 1, 3]], totals[0].expand(3)) and w[2] == 0 and w[4] == 0
    assert float(w[labels].mean()) == pytest.approx(1.0)
    w_half = class_weights(labels, 5, 0.5)
    assert float(w_half[0] / w_half[1]) == pytest.approx(math.sqrt(45), rel=1e-5)
    # The weighted loss is torch's weighted cross-entropy: sum_i w_yi * ce_i / sum_i w_yi.
    logits = torch.randn(100, 5)
    ce = torch.nn.functional.cross_entropy(logits, labels, reduction="none")
    assert torch.allclose(_bc_loss(logits, labels, w), (w[labels] * ce).sum() / w[labels].sum())


@pytest.mark.slow
def test_class_balanced_dagger_raises_the_rare_actions_probability():
    """The same DAgger run with ``imitation_class_balance`` 1 gives the lane changes the expert
    chose more probability on their states than plain cross-entropy does."""
    probs = {}
    for balance in (0.0, 1.0):
        cfg = TrainConfig(
            **TINY,
            imitation_iterations=3,
            imitation_class_balance=balance,
            scenario="highway",
            env={"action_type": "meta"},
        )
        runner = SelfPlayRunner(make_env(cfg), cfg, None, log=lambda _: None)
        runner.alg.train_mode()
        dagger(runner, log=lambda _: None)
        torch.manual_seed(0)
        venv = make_env(cfg.replace(num_worlds=64, seed=1)).venv
        obs = venv.reset(seed=1)
        rare = []
        for _ in range(60):
            lab = venv.scripted_actions()
            with torch.no_grad():
                p = torch.softmax(runner.alg.actor.actor_output(obs), -1)
            rare.append(p[lab != 1].gather(1, lab[lab != 1].unsqueeze(1)))
            obs = venv.step(lab)[0]
        probs[balance] = float(torch.cat(rare).mean())
    assert probs[1.0] > probs[0.0]


@pytest.mark.slow
def test_dagger_resets_the_worlds_every_n_policy_iterations():
    cfg = TrainConfig(
        **TINY, imitation_iterations=5, imitation_reset_interval=2, scenario="highway", env={"action_type": "meta"}
    )
    runner = SelfPlayRunner(make_env(cfg), cfg, None, log=lambda _: None)
    runner.alg.train_mode()
    seeds = []
    reset = runner.env.reset
    runner.env.reset = lambda seed: (seeds.append(seed), reset(seed))[1]
    records = dagger(runner, log=lambda _: None)
    assert seeds == [cfg.seed + RESET_SEED_OFFSET + 2, cfg.seed + RESET_SEED_OFFSET + 4]
    assert all(math.isfinite(r["bc_loss"]) for r in records)
    # The iterations after a reset start from every car's first step.
    assert runner.env.episode_length_buf.max() <= cfg.num_steps_per_env


@pytest.mark.slow
def test_training_with_imitation_is_recorded_and_not_repeated_on_resume(tmp_path):
    cfg = TrainConfig(**TINY, imitation_iterations=2, iterations=2, save_interval=1)
    lines = []
    train(cfg, tmp_path, log=lines.append)
    assert sum(line.startswith("imitation") for line in lines) == 2
    assert sum(line.startswith("it ") for line in lines) == 2
    data = read_checkpoint(tmp_path / LAST)
    assert len(data["imitation_history"]) == 2
    more = []
    train(None, tmp_path, resume=True, iterations=3, log=more.append)
    assert not any(line.startswith("imitation") for line in more)
    assert sum(line.startswith("it ") for line in more) == 1


@pytest.mark.slow
def test_validation_keeps_the_best_policy_and_leaves_the_curve_alone(tmp_path):
    from mazone.policies.eval import evaluate_vector
    from mazone.policies.loader import load_policy

    base = TrainConfig(**TINY, imitation_iterations=1, iterations=2, save_interval=1)
    plain = train(base, tmp_path / "a", log=lambda _: None)
    val = base.replace(validation_episodes=16)
    lines = []
    run = train(val, tmp_path / "b", log=lines.append)
    keys = ("mean_return", "loss_value", "loss_surrogate")
    assert [[h[k] for k in keys] for h in plain.history] == [[h[k] for k in keys] for h in run.history]
    assert not (tmp_path / "a" / "best.pt").exists()
    # Validated after DAgger (iteration 0) and after each PPO iteration; the best is kept.
    assert sum(line.startswith("validation") for line in lines) == 3
    rates = [run.imitation_history[-1]["validation_success_rate"]] + [h["validation_success_rate"] for h in run.history]
    best = run.best_validation
    assert best["validation_success_rate"] == max(rates) and int(best["iteration"]) == rates.index(max(rates))
    # best.pt is that policy: evaluating it again gives the recorded figure.
    policy = load_policy(str(tmp_path / "b" / "best.pt"), "intersection")
    again = evaluate_vector(policy, "intersection", episodes=16, seed=val.validation_seed, num_learned=2)
    assert again["success_rate"] == best["validation_success_rate"]
    assert read_checkpoint(tmp_path / "b" / LAST)["best_validation"] == best


@pytest.mark.slow
def test_same_seed_same_imitation():
    cfg = TrainConfig(**TINY, imitation_iterations=2)
    out = []
    for _ in range(2):
        runner = SelfPlayRunner(make_env(cfg), cfg, None, log=lambda _: None)
        runner.alg.train_mode()
        dagger(runner, log=lambda _: None)
        out.append(np.concatenate([p.detach().numpy().ravel() for p in runner.alg.actor.parameters()]))
    assert np.array_equal(out[0], out[1])


def test_anchor_regresses_after_each_ppo_update(tmp_path, monkeypatch):
    """After each PPO update the anchor's steps move the actor towards the expert's labels of that
    rollout's states: its imitation loss on them falls (full batch, before and after)."""
    from mazone.policies import imitation

    calls = []
    original = imitation.Anchor.update

    def update(self):
        x, mask = imitation._actor_input(self.actor, torch.stack([o for o in self.obs]).reshape(-1))
        labels = torch.stack(self.labels).reshape(-1, *self.labels[0].shape[1:])
        with torch.no_grad():
            before = float(imitation._bc_loss(self.actor.actor_output(x, mask), labels))
        loss = original(self)
        with torch.no_grad():
            after = float(imitation._bc_loss(self.actor.actor_output(x, mask), labels))
        calls.append((before, after, len(self.obs)))
        return loss

    monkeypatch.setattr(imitation.Anchor, "update", update)
    cfg = TrainConfig(**TINY, imitation_iterations=1, imitation_anchor_updates=5, iterations=2)
    runner = train(cfg, None, log=lambda _: None)
    assert all(math.isfinite(r["loss_imitation"]) for r in runner.history)
    assert len(calls) == 2  # one anchor fit per PPO iteration
    assert all(after < before and cleared == 0 for before, after, cleared in calls), calls


@pytest.mark.slow
def test_meta_expert_drives_the_highway_safely():
    import mazone

    env = mazone.vector_env("highway", num_worlds=24, num_learned=4, action_type="meta")
    env.reset(seed=3)
    events, speeds, labels = [], [], []
    for _ in range(250):
        a = env.scripted_actions()
        assert a.dtype == torch.long and a.shape == (env.num_envs,)
        labels.append(a)
        _, _, term, trunc, info = env.step(a)
        speeds.append(info["speed"].float().mean())
        events.append(info["event"][term | trunc])
    events = torch.cat(events)
    names = env.event_names()
    collisions = float((events == names.index("collision")).float().mean())
    assert events.numel() > 50 and collisions <= 0.05, (events.numel(), collisions)
    assert float(torch.stack(speeds).mean()) > 21.0
    seen = torch.cat(labels).unique().tolist()
    assert {0, 2}.issubset(seen) or {0, 2} & set(seen), seen  # MOBIL lane changes happen
    assert {1, 3}.issubset(seen)


@pytest.mark.slow
def test_meta_expert_brakes_before_it_changes_lanes():
    """Where the expert's speed decision is SLOWER it says SLOWER, even when MOBIL wants a lane
    change (a policy that misses the change still brakes); lane changes happen elsewhere. The cars
    are driven by a policy that always presses FASTER, so that they close in on slower cars."""
    import mazone
    from mazone.core.actions.meta import META_EXPERT_HORIZON

    env = mazone.vector_env("highway", num_worlds=32, num_learned=4, action_type="meta")
    env.reset(seed=5)
    adapter, world = env.variant.actions, env.world
    changes = brakes = 0
    for _ in range(200):
        label = env.scripted_actions()
        reach = world.state.speed[:, :4] + META_EXPERT_HORIZON * world.ctl.accel[:, :4]
        goal = (reach.unsqueeze(-1) - adapter.speeds).abs().argmin(-1).reshape(-1)
        slower = goal < adapter.speed_idx.reshape(-1)
        alive = world.state.alive[:, :4].reshape(-1)
        assert bool((label[slower & alive] == 4).all())
        changes += int(((label == 0) | (label == 2)).sum())
        brakes += int((slower & alive).sum())
        env.step(torch.full_like(label, 3))
    assert changes > 0 and brakes > 0, (changes, brakes)


@pytest.mark.slow
def test_yield_violation_counts_running_a_hold_and_never_the_scripted_driver():
    import mazone

    weights = {"progress": 1.0, "yield_violation": -1.0}
    env = mazone.vector_env("intersection", num_worlds=32, num_learned=4, reward=weights)
    env.reset(seed=1)
    obeyed = 0.0
    for _ in range(200):
        _, _, _, _, info = env.step(env.scripted_actions())
        obeyed += float(info["reward_terms"]["yield_violation"].sum())
    env.reset(seed=1)
    ran = 0.0
    straight = torch.tensor([[1.0, 0.0]]).expand(env.num_envs, 2)
    for _ in range(200):
        held = env.world.must_yield[:, :4].reshape(-1).clone()
        _, reward, _, _, info = env.step(straight)
        v = info["reward_terms"]["yield_violation"]
        assert bool((held | (v == 0)).all())  # only a car that was held can run the hold
        ran += float(v.sum())
    # The scripted driver obeys its own holds (a rare exception: a hold dropped by an emergency).
    assert ran > 0 and obeyed <= 0.05 * ran, (obeyed, ran)


@pytest.mark.slow
def test_resume_on_the_real_engine_continues_exactly(tmp_path):
    cfg = TrainConfig(**TINY, imitation_iterations=1, imitation_anchor_updates=3, iterations=4, save_interval=2)
    full = SelfPlayRunner(make_env(cfg), cfg, tmp_path / "a", log=lambda _: None)
    full.learn(4)
    resumed = SelfPlayRunner(make_env(cfg), cfg, tmp_path / "b", log=lambda _: None)
    resumed.load(tmp_path / "a" / "model_000002.pt")
    assert resumed.iteration == 2
    resumed.learn(2)
    for key, value in full.alg.get_policy().state_dict().items():
        assert torch.equal(value, resumed.alg.get_policy().state_dict()[key]), key
    assert [h["mean_return"] for h in full.history[2:]] == [h["mean_return"] for h in resumed.history[2:]]


@pytest.mark.slow
@pytest.mark.parametrize(("stop_after", "scenario"), [(1, "intersection"), (3, "intersection"), (2, "highway_meta")])
def test_run_interrupted_during_dagger_resumes_exactly(tmp_path, monkeypatch, stop_after, scenario):
    """Ctrl-C in the DAgger phase loses at most the iteration in flight: last.pt is written after
    every DAgger iteration (with the phase's Adam state and buffer) and --resume continues the
    phase, then PPO, bit-identically to an uninterrupted run (stop_after 3: interrupted between
    the last DAgger iteration and the first PPO one, after the post-DAgger validation)."""
    import mazone.policies.imitation as imitation

    cfg = TrainConfig(
        **TINY, imitation_iterations=3, imitation_buffer=2, iterations=2, save_interval=1, validation_episodes=8
    )
    if scenario == "highway_meta":  # discrete labels, action masks in the buffer, MOBIL's neighbour lists
        cfg = cfg.replace(scenario="highway", env={"action_type": "meta"})
    full = train(cfg, tmp_path / "full", log=lambda _: None)

    real = imitation.Dagger._iteration
    calls = {"n": 0}

    def interrupting(self, obs):
        if calls["n"] == stop_after:
            raise KeyboardInterrupt
        calls["n"] += 1
        return real(self, obs)

    def first_ppo_iteration(self, *args):
        raise KeyboardInterrupt

    monkeypatch.setattr(imitation.Dagger, "_iteration", interrupting)
    monkeypatch.setattr(SelfPlayRunner, "_record", first_ppo_iteration)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, tmp_path / "cut", log=lambda _: None)
    data = read_checkpoint(tmp_path / "cut" / LAST)
    assert len(data["imitation_history"]) == stop_after and data["iteration"] == 0
    store = tmp_path / "cut" / "dagger"
    if stop_after < 3:
        assert data["imitation_state"]["iteration"] == stop_after
        # the buffer lives beside last.pt, one file per buffered iteration, each written once
        files = data["imitation_state"]["buffer_files"]
        assert files == [f"batch_{i:06d}.pt" for i in range(max(0, stop_after - 2), stop_after)]
        assert sorted(f.name for f in store.iterdir()) == files
        assert "buffer" not in data["imitation_state"]
    else:
        assert data["imitation_state"] is None  # the phase is done: no buffer in the checkpoint
        assert not store.exists()
        assert "validation_success_rate" in data["imitation_history"][-1]
    monkeypatch.undo()
    if stop_after < 3:  # a DAgger checkpoint without its buffer folder is refused, naming the file
        moved = tmp_path / "moved"
        moved.mkdir()
        (moved / LAST).write_bytes((tmp_path / "cut" / LAST).read_bytes())
        with pytest.raises(CheckpointError, match="DAgger buffer file .* is missing"):
            train(None, moved, resume=True, log=lambda _: None)
    lines = []
    resumed = train(None, tmp_path / "cut", resume=True, log=lines.append)
    assert not store.exists()  # removed once the phase is done
    assert sum(line.startswith("imitation") for line in lines) == 3 - stop_after
    assert sum(line.startswith("validation") for line in lines) == (3 if stop_after < 3 else 2)
    for key, value in full.alg.get_policy().state_dict().items():
        assert torch.equal(value, resumed.alg.get_policy().state_dict()[key]), key

    def strip(records):  # timings differ; nan (no episode ended) compares equal as text
        return json.dumps([{k: v for k, v in r.items() if not k.endswith("_s")} for r in records])

    assert strip(full.imitation_history) == strip(resumed.imitation_history)
    assert strip(full.history) == strip(resumed.history)
    assert full.best_validation == resumed.best_validation
