"""Shared-policy PPO training with rsl-rl: the training loop and exact resume.

One policy drives every learned car (parameter sharing). :class:`SelfPlayRunner` is an rsl-rl
:class:`~rsl_rl.runners.OnPolicyRunner` whose PPO, models and rollout storage are rsl-rl's own; it
replaces the runner's loop to add, per iteration: the opponent-pool draw
(:mod:`mazone.policies.selfplay`), one log line, tensorboard scalars, and atomic checkpoints
(:mod:`mazone.policies.checkpoint`: ``last.pt`` every iteration, ``model_<iteration>.pt`` every
``save_interval``) that hold the complete training state, so ``resume`` continues exactly.

Run layout (``out_dir``): ``config.toml`` (the resolved :class:`TrainConfig`), ``last.pt``,
``model_<iteration>.pt``, ``policy.pt`` (inference-only final policy), ``best.pt`` (with
``validation_episodes``: the inference policy that did best on the held-out validation trips),
``history.json`` (one record per iteration) and ``tb/`` (tensorboard).
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import math
import numbers
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import torch
from rsl_rl.runners import OnPolicyRunner
from rsl_rl.utils import check_nan

import mazone
from mazone.atomic import write_bytes_atomic
from mazone.policies.checkpoint import Checkpoint, CheckpointError, plain_data, read_checkpoint, save_checkpoint
from mazone.policies.config import TrainConfig, config_to_toml
from mazone.policies.imitation import BUFFER_DIR, Anchor, Dagger
from mazone.policies.loader import load_policy
from mazone.policies.networks import layout_to_ranges
from mazone.policies.optim import fuse_rsl_optimizer
from mazone.policies.rsl_adapter import OUTCOME_KEYS, MazoneVecEnv
from mazone.policies.selfplay import OpponentPool, as_opponent
from mazone.policies.stats import EpisodeStats

LAST = "last.pt"
"""The run's latest full training state (``--resume`` continues from it)."""
FINAL_POLICY = "policy.pt"
"""The inference policy a run ends with."""
BEST_POLICY = "best.pt"
"""The inference policy that did best on the validation trips."""


def make_env(cfg: TrainConfig) -> MazoneVecEnv:
    """The training environment of ``cfg``: ``mazone.vector_env`` wrapped for rsl-rl (with
    ``cfg.compile``, the engine's ``compile`` key set)."""
    env = {**cfg.env, "compile": True} if cfg.compile else cfg.env
    venv = mazone.vector_env(
        cfg.scenario,
        num_worlds=cfg.num_worlds,
        device=cfg.device,
        num_learned=cfg.num_learned,
        **env,
    )
    fraction = cfg.opponent_fraction if cfg.opponents == "pool" else 0.0
    return MazoneVecEnv(venv, opponent_fraction=fraction, seed=cfg.seed)


def build_rsl_cfg(cfg: TrainConfig, env: MazoneVecEnv) -> dict[str, object]:
    """The rsl-rl runner config (plain data: it is stored in every checkpoint)."""
    if cfg.network == "residual_set":
        model: dict[str, object] = {
            "class_name": "mazone.policies.networks:ResidualSetModel",
            "observation_layout": layout_to_ranges(env.venv.observation_layout),
            "encoder_dim": cfg.encoder_dim,
            "hidden_dim": cfg.hidden_dim,
            "num_residual_blocks": cfg.num_residual_blocks,
        }
    else:
        model = {
            "class_name": "mazone.policies.networks:MLPPolicyModel",
            "hidden_dims": list(cfg.mlp_hidden_dims),
        }
    model.update(activation=cfg.activation, obs_normalization=cfg.obs_normalization)
    actor = copy.deepcopy(model)
    if env.discrete:
        actor["distribution_cfg"] = {"class_name": "mazone.policies.distributions:MaskedCategorical"}
    else:
        actor["distribution_cfg"] = {
            "class_name": "rsl_rl.modules.distribution:GaussianDistribution",
            "init_std": cfg.init_std,
            "std_type": "log",
        }
        actor["output_activation"] = "tanh"
    return {
        "num_steps_per_env": cfg.num_steps_per_env,
        "save_interval": cfg.save_interval,
        "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
        "check_for_nan": True,
        "algorithm": {
            "class_name": "rsl_rl.algorithms:PPO",
            "learning_rate": cfg.learning_rate,
            "schedule": cfg.schedule,
            "desired_kl": cfg.desired_kl,
            "num_learning_epochs": cfg.num_learning_epochs,
            "num_mini_batches": cfg.num_mini_batches,
            "clip_param": cfg.clip_param,
            "gamma": cfg.gamma,
            "lam": cfg.lam,
            "value_loss_coef": cfg.value_loss_coef,
            "entropy_coef": cfg.entropy_coef,
            "max_grad_norm": cfg.max_grad_norm,
            "use_clipped_value_loss": True,
        },
        "actor": actor,
        "critic": copy.deepcopy(model),
    }


class SelfPlayRunner(OnPolicyRunner):
    """rsl-rl ``OnPolicyRunner`` with self-play, per-iteration logging and exact checkpoints."""

    def __init__(
        self,
        env: MazoneVecEnv,
        cfg: TrainConfig,
        out_dir: str | Path | None = None,
        log: Callable[[str], None] = print,
    ) -> None:
        """Build rsl-rl's PPO (actor, critic, storage) for ``env``.

        Args:
            env: The wrapped engine (:func:`make_env`).
            cfg: The training configuration.
            out_dir: Run folder for checkpoints, history and tensorboard; ``None`` writes nothing
                (and ``opponents = "pool"`` then needs ``opponent_checkpoints``).
            log: Receives one line per iteration.

        """
        self.train_config = cfg
        self.rsl_cfg = build_rsl_cfg(cfg, env)
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.log_fn = log
        torch.manual_seed(cfg.seed)
        # rsl-rl prints the models and observation sets; keep the console to one line per iteration.
        with contextlib.redirect_stdout(io.StringIO()):
            super().__init__(env, copy.deepcopy(self.rsl_cfg), log_dir=None, device=cfg.device)
        # rsl-rl's PPO optimizer (its "adam": torch's default Adam) on the same parameters, with
        # the fused kernel.
        self.alg.optimizer = fuse_rsl_optimizer(self.alg.optimizer)
        self.env: MazoneVecEnv
        self.iteration = 0
        self.history: list[dict[str, float]] = []
        self.imitation_history: list[dict[str, float]] = []
        self.best_validation: dict[str, float] | None = None
        """The best :meth:`validate` figures so far (``iteration``, ``validation_*``)."""
        self.dagger: Dagger | None = None
        """The DAgger phase while it runs or after a resume into it."""
        self.anchor: Anchor | None = Anchor(self) if cfg.imitation_anchor_updates else None
        self.stats = EpisodeStats(env.num_envs, cfg.device)
        self.pool: OpponentPool | None = None
        if cfg.opponents == "pool":
            if self.out_dir is None and not cfg.opponent_checkpoints:
                raise ValueError("opponents = 'pool' needs an out_dir or opponent_checkpoints")
            self.pool = OpponentPool(cfg, self.out_dir or Path("."))
        self.writer = None
        if self.out_dir is not None:
            from torch.utils.tensorboard import SummaryWriter

            self.out_dir.mkdir(parents=True, exist_ok=True)
            self.writer = SummaryWriter(log_dir=str(self.out_dir / "tb"), flush_secs=10)

    def learn(self, num_learning_iterations: int, init_at_random_ep_len: bool = False) -> None:
        """Run ``num_learning_iterations`` PPO iterations (inference-mode rollout + update)."""
        if init_at_random_ep_len:
            raise ValueError("init_at_random_ep_len is not supported: the engine owns episode lengths")
        cfg = self.train_config
        self.alg.train_mode()
        if self.iteration == 0 and len(self.imitation_history) < cfg.imitation_iterations:
            self._imitate()
        if self.pool is not None and not self.pool.fixed + self.pool.recent:
            # The policy PPO starts from (after the DAgger phase, if any) is the first opponent:
            # snapshotted before the phase, the opponents were the untrained network until the
            # first save_interval.
            self._save_snapshot()
        anchor = self.anchor
        obs = self.env.get_observations().to(self.device)
        end = self.iteration + num_learning_iterations
        while self.iteration < end:
            if self.pool is not None and self.iteration % cfg.opponent_resample_interval == 0:
                self.env.set_opponent(as_opponent(self.pool.draw()))
            start = time.perf_counter()
            with torch.inference_mode():
                for _ in range(cfg.num_steps_per_env):
                    if anchor is not None:
                        anchor.record(obs)
                    actions = self.alg.act(obs)
                    obs, rewards, dones, extras = self.env.step(actions.to(self.env.device))
                    check_nan(obs, rewards, dones)
                    obs, rewards, dones = (
                        obs.to(self.device),
                        rewards.to(self.device),
                        dones.to(self.device),
                    )
                    self.alg.process_env_step(obs, rewards, dones, extras)
                    self.stats.step(rewards, dones, extras)
                collect = time.perf_counter() - start
                self.alg.compute_returns(obs)
            losses = self.alg.update()
            if anchor is not None:
                losses["imitation"] = anchor.update()
            learn = time.perf_counter() - start - collect
            self.iteration += 1
            self.current_learning_iteration = self.iteration
            self._record(losses, collect, learn, end)
            if cfg.validation_episodes and self.iteration % cfg.validation_interval == 0:
                self.validate()
            if self.out_dir is not None:
                if self.iteration % cfg.save_interval == 0:
                    self._save_snapshot()
                elif self.iteration == end:  # the run's last weights, outside the opponent pool: a run
                    self._save_snapshot(pool=False)  # extended by --resume draws what an unbroken one would
                self.save(self.out_dir / LAST)
                if cfg.record_every and self.iteration % cfg.record_every == 0:
                    self.record_episode(self.out_dir / "recordings" / f"iter_{self.iteration}.rrd")
        if self.writer is not None:
            self.writer.flush()

    def _imitate(self) -> None:
        """The DAgger phase (or what is left of it after a resume); with a run folder ``last.pt``
        is written after every DAgger iteration (with the phase's state until it is done), and
        the policy it ends with is validated like the PPO iterations'."""
        if self.dagger is None:
            self.dagger = Dagger(self)
        dagger = self.dagger

        def after_iteration() -> None:
            self.imitation_history.append(dagger.records[-1])
            if dagger.done and self.train_config.validation_episodes:
                self.validate()
            if self.out_dir is not None:
                state = self.save(self.out_dir / LAST)
                dagger.prune(self.out_dir / BUFFER_DIR, state or {})

        dagger.run(self.log_fn, after_iteration)
        self.dagger = None

    def record_episode(self, out: str | Path) -> Path:
        """Record one evaluation episode of the current policy (deterministic actions) with Rerun.

        The recording (``mazone.viz.rollout.record_policy``: road, cars, events, per-agent series)
        is written atomically to ``out``; the policy goes through an inference checkpoint, exactly
        what ``mazone record`` would load.
        """
        from mazone.policies.loader import load_policy
        from mazone.viz.rollout import record_policy

        cfg = self.train_config
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(f".{out.stem}.policy.pt")
        self.export_policy(tmp)
        try:
            policy = load_policy(str(tmp), cfg.scenario)
            summary = record_policy(policy, cfg.scenario, out, cfg.record_steps, seed=cfg.seed + self.iteration)
        finally:
            tmp.unlink(missing_ok=True)
        self.log_fn(f"recorded {out} ({summary.steps} steps)")
        return out

    def validate(self) -> dict[str, float]:
        """Evaluate the current policy on ``validation_episodes`` held-out trips (deterministic
        actions, :func:`mazone.policies.eval.evaluate_vector` with ``validation_seed``).

        The best policy so far by success rate (ties: the earlier one) is kept in
        :attr:`best_validation` and, with a run folder, written to ``OUT/best.pt`` (atomically).
        The figures go into the latest history record (``validation_*``), the log and tensorboard.
        The torch RNG is restored afterwards: validation does not change the training curve.
        """
        from mazone.policies.eval import evaluate_vector

        cfg = self.train_config
        rng = torch.get_rng_state()
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / FINAL_POLICY  # the current policy, exported to be loaded as mazone eval would
            self.export_policy(path)
            policy = load_policy(str(path), cfg.scenario)
            res = evaluate_vector(
                policy,
                cfg.scenario,
                episodes=cfg.validation_episodes,
                seed=cfg.validation_seed,
                num_learned=cfg.num_learned,
            )
            figures = {
                "iteration": float(self.iteration),
                **{
                    f"validation_{k}": float(res[k])
                    for k in ("success_rate", "collision_rate", "off_road_rate", "timeout_rate", "mean_speed_mps")
                },
            }
            best = self.best_validation
            improved = best is None or figures["validation_success_rate"] > best["validation_success_rate"]
            if improved:
                self.best_validation = figures
                if self.out_dir is not None:
                    self.export_policy(self.out_dir / BEST_POLICY)
        torch.set_rng_state(rng)
        records = self.history if self.iteration else self.imitation_history  # iteration 0: after DAgger
        if records:
            records[-1].update({k: v for k, v in figures.items() if k != "iteration"})
        if self.out_dir is not None and self.history:
            write_bytes_atomic(self.out_dir / "history.json", _history_json(self.history))
        if self.writer is not None:
            for key, value in figures.items():
                if key != "iteration":
                    self.writer.add_scalar(f"Validation/{key[11:]}", value, self.iteration)
        f = {k[11:]: v for k, v in figures.items() if k.startswith("validation_")}
        self.log_fn(
            f"validation after iteration {self.iteration} | {cfg.validation_episodes} trips, seed "
            f"{cfg.validation_seed} | success {f['success_rate']:6.1%} | collision {f['collision_rate']:6.1%} | "
            f"off-road {f['off_road_rate']:6.1%} | timeout {f['timeout_rate']:6.1%} | speed "
            f"{f['mean_speed_mps']:.2f} m/s | best: iteration {int(self.best_validation['iteration'])}"
            + (" (new)" if improved else "")
        )
        return figures

    def save(self, path: str | Path, infos: dict[str, object] | None = None) -> Checkpoint | None:
        """Write the full training state to ``path`` atomically. During the DAgger phase its
        buffer goes to ``dagger/`` beside ``path`` (:meth:`mazone.policies.imitation.Dagger.state_dict`);
        returns the DAgger state written (``None`` outside the phase)."""
        payload = runner_payload(self, training=True, infos=infos, store=Path(path).parent / BUFFER_DIR)
        save_checkpoint(path, payload)
        return payload.get("imitation_state")

    def export_policy(self, path: str | Path) -> Path:
        """Write an inference-only checkpoint (actor, config, spaces; no optimizer or env state)."""
        return save_checkpoint(path, runner_payload(self, training=False))

    def load(
        self,
        path: str | Path,
        load_cfg: dict[str, bool] | None = None,
        strict: bool = True,
        map_location: str | None = None,
    ) -> dict[str, object]:
        """Restore a training checkpoint written by :meth:`save` (``weights_only`` load)."""
        return restore_runner(self, read_checkpoint(path), path, load_cfg, strict)

    def _save_snapshot(self, pool: bool = True) -> None:
        """``model_<iteration>.pt``; with an opponent pool and ``pool``, added to it (the
        snapshots every ``save_interval`` and the first one)."""
        name = f"model_{self.iteration:06d}.pt"
        if self.pool is not None and pool:
            self.pool.add(name)  # before saving: the checkpoint's pool state includes itself
        self.save(self.out_dir / name)

    def _record(self, losses: dict[str, float], collect: float, learn: float, end: int) -> None:
        summary = self.stats.summary()
        samples = self.env.num_envs * self.train_config.num_steps_per_env
        std = self.alg.get_policy().output_std.mean().item()
        record = {
            "iteration": float(self.iteration),
            "agent_steps_per_s": samples / (collect + learn),
            "collect_agent_steps_per_s": samples / collect,
            "collect_s": collect,
            "learn_s": learn,
            "learning_rate": float(self.alg.learning_rate),
            "action_std": std,
            **{f"loss_{k}": float(v) for k, v in losses.items()},
            **summary,
        }
        self.history.append(record)

        def fmt(value: float, spec: str, width: int) -> str:  # "-" where no episode finished (nan)
            return format(value, spec) if math.isfinite(value) else "-".rjust(width)

        rate = lambda event: fmt(summary.get(OUTCOME_KEYS[event], math.nan), "6.1%", 6)  # noqa: E731
        self.log_fn(
            f"it {self.iteration:>5}/{end} | {record['agent_steps_per_s']:>9,.0f} agent-steps/s | "
            f"return {fmt(summary['mean_return'], '8.3f', 8)} | success {rate('arrived')} | "
            f"collision {rate('collision')} | off-road {rate('off_road')} | "
            f"timeout {rate('timeout')} | episodes {int(summary['episodes']):>6} | "
            f"lr {self.alg.learning_rate:.1e} | std {std:.3f}"
        )
        if self.writer is not None:
            for key, value in record.items():
                if key != "iteration" and math.isfinite(value):
                    tag = key if "/" in key else f"Train/{key}"
                    self.writer.add_scalar(tag, value, self.iteration)
        if self.out_dir is not None:
            write_bytes_atomic(self.out_dir / "history.json", _history_json(self.history))


def _history_json(history: list[dict[str, float]]) -> str:
    """``history.json``: strict JSON, a figure with nothing to average (no episode ended in the
    iteration: NaN in memory) as ``null``."""

    def finite(v: object) -> object:
        return None if isinstance(v, numbers.Real) and not math.isfinite(float(v)) else v

    clean = [{k: finite(v) for k, v in h.items()} for h in history]
    return json.dumps(clean, indent=1, allow_nan=False)


def train(
    cfg: TrainConfig | None,
    out_dir: str | Path | None,
    resume: bool = False,
    iterations: int | None = None,
    log: Callable[[str], None] = print,
    _last: Checkpoint | None = None,
    compile: bool | None = None,  # noqa: A002
) -> SelfPlayRunner:
    """Train until ``iterations`` (default ``cfg.iterations``) PPO iterations are done in total.

    Args:
        cfg: The training config; must be ``None`` with ``resume`` (the stored one is used).
        out_dir: Run folder (``None``: nothing is written; no resume).
        resume: Continue the run in ``out_dir`` from ``last.pt``: the engine state, the RNGs,
            the optimizer and the opponent pool continue exactly.
        iterations: New total iteration count (e.g. to extend a resumed run).
        compile: With ``resume``: run the training engine compiled (``True``) or eager
            (``False``) from here on, whatever the run used (``None``: as stored). The engine's
            state does not depend on it, but the continuation then follows the uninterrupted run
            to float rounding only.
        log: Receives one line per iteration.
        _last: (internal) the run's ``last.pt`` as the caller already read it with
            :func:`read_checkpoint` (``mazone train --resume``), so that it is read once.

    """
    if out_dir is not None and Path(out_dir).exists() and not Path(out_dir).is_dir():
        raise ValueError(f"run folder {str(out_dir)!r} exists and is not a folder")
    if resume:
        if out_dir is None:
            raise ValueError("resume needs out_dir")
        if cfg is not None:
            raise ValueError("resume uses the run's stored config: pass cfg=None")
        data = _last if _last is not None else read_checkpoint(Path(out_dir) / LAST)
        cfg = TrainConfig.from_dict(data["train_config"], source=str(Path(out_dir) / LAST))
    elif cfg is None:
        raise ValueError("cfg is required unless resume is set")
    elif out_dir is not None and (Path(out_dir) / LAST).exists():
        raise ValueError(
            f"{str(out_dir)!r} already holds a run ({LAST}); pass resume=True (--resume on the command line) "
            "or another out dir"
        )
    if iterations is not None:
        if resume and iterations < int(data["iteration"]):
            raise ValueError(
                f"the run in {str(out_dir)!r} has done {int(data['iteration'])} iterations already: iterations "
                f"= {iterations} is below that (it is the total to reach, not a number to add)"
            )
        cfg = cfg.replace(iterations=iterations)
    if compile is not None:
        if not resume:
            raise ValueError("compile= is for resume; set it in the config otherwise")
        if compile != cfg.compile:
            log(f"resume: the training engine runs {'compiled' if compile else 'eagerly'} from here on")
        cfg = cfg.replace(compile=bool(compile))
    env = make_env(cfg)
    runner = SelfPlayRunner(env, cfg, out_dir, log=log)
    if resume:
        restore_runner(runner, data, Path(out_dir) / LAST)
    elif out_dir is not None:
        write_bytes_atomic(Path(out_dir) / "config.toml", config_to_toml(cfg))
    remaining = cfg.iterations - runner.iteration
    if remaining > 0:
        runner.learn(remaining)
    if out_dir is not None:
        runner.export_policy(Path(out_dir) / FINAL_POLICY)
    return runner


def runner_payload(
    runner: SelfPlayRunner, training: bool = True, infos: dict[str, object] | None = None, store: Path | None = None
) -> Checkpoint:
    """The checkpoint of ``runner`` (plain data and tensors, the keys of the module docstring):
    the full training state, or with ``training=False`` the inference policy only; ``store``:
    where a DAgger phase in progress keeps its buffer (``None``: inline)."""
    env, venv = runner.env, runner.env.venv
    spaces = {
        "obs_dim": int(venv.obs_dim),
        "critic_obs_dim": int(venv.critic_obs_dim),
        "action_type": env.action_type,
        "num_actions": env.num_actions,
        "discrete": env.discrete,
        "feature_names": [str(n) for n in venv.feature_names],
        "observation_layout": layout_to_ranges(venv.observation_layout),
    }
    config = venv.config.to_dict() if hasattr(venv.config, "to_dict") else vars(venv.config)
    payload: Checkpoint = {
        "kind": "training" if training else "policy",
        "mazone_version": mazone.__version__,
        "scenario": runner.train_config.scenario,
        "train_config": runner.train_config.to_dict(),
        "env_config": plain_data({k: v for k, v in config.items() if k != "compile"}),  # (the training engine's)
        "spaces": spaces,
        "rsl_cfg": copy.deepcopy(runner.rsl_cfg),
        "iteration": runner.iteration,
        "actor_state_dict": runner.alg.get_policy().state_dict(),
        "history": [dict(h) for h in runner.history],
        "imitation_history": [dict(h) for h in runner.imitation_history],
        "best_validation": dict(runner.best_validation) if runner.best_validation is not None else None,
    }
    if training:
        payload.update(
            critic_state_dict=runner.alg._raw_critic.state_dict(),
            optimizer_state_dict=runner.alg.optimizer.state_dict(),
            learning_rate=float(runner.alg.learning_rate),
            rng_state=torch.get_rng_state(),
            env_state=runner.env.state_dict(),
            stats_state=runner.stats.state_dict(),
            opponent_state=runner.pool.state_dict() if runner.pool is not None else None,
            anchor_optimizer_state_dict=runner.anchor.optimizer.state_dict() if runner.anchor is not None else None,
            imitation_state=(
                runner.dagger.state_dict(store) if runner.dagger is not None and not runner.dagger.done else None
            ),
            infos=infos,
        )
    return payload


def restore_runner(
    runner: SelfPlayRunner,
    data: Checkpoint,
    path: str | Path,
    load_cfg: dict[str, bool] | None = None,
    strict: bool = True,
) -> dict[str, object]:
    """Restore ``runner`` from the training checkpoint ``data`` read from ``path`` (checks that it
    is one, for the runner's scenario and network/PPO config); returns its ``infos``."""
    if data.get("scenario") != runner.train_config.scenario:
        raise CheckpointError(
            f"checkpoint {str(path)!r} was trained on scenario {data.get('scenario')!r}, "
            f"not {runner.train_config.scenario!r}"
        )
    if data.get("kind") != "training":
        raise CheckpointError(f"checkpoint {str(path)!r} holds no training state (kind {data.get('kind')!r})")
    if data["rsl_cfg"] != runner.rsl_cfg:
        raise CheckpointError(f"checkpoint {str(path)!r} was made with another network/PPO configuration")
    runner.alg.load(data, load_cfg, strict)
    runner.iteration = int(data["iteration"])
    runner.current_learning_iteration = runner.iteration
    runner.history = list(data["history"])
    runner.imitation_history = list(data.get("imitation_history", []))
    runner.best_validation = data.get("best_validation")
    torch.set_rng_state(data["rng_state"])
    if data["env_state"] is not None:
        runner.env.load_state_dict(data["env_state"])
    else:
        # The engine could not save its state: continue from freshly reset worlds (seeded by
        # the iteration), which is reproducible but not the run that would have continued.
        runner.env.reset(seed=runner.train_config.seed + 1_000_003 * runner.iteration)
        runner.log_fn(
            f"resume: the engine has no state_dict(); worlds were reset at iteration "
            f"{runner.iteration} (the continuation is reproducible, not bit-identical)"
        )
    runner.stats.load_state_dict(data["stats_state"])
    imitation = data.get("imitation_state")
    if imitation is not None:  # interrupted during DAgger: continue the phase where it was
        if int(imitation["iteration"]) != len(runner.imitation_history):
            raise CheckpointError(
                f"checkpoint {str(path)!r}: its DAgger state ({imitation['iteration']} iterations) does "
                f"not match its imitation history ({len(runner.imitation_history)} records)"
            )
        runner.dagger = Dagger(runner)
        try:
            runner.dagger.load_state_dict(imitation, store=Path(path).parent / BUFFER_DIR)
        except ValueError as exc:
            raise CheckpointError(f"checkpoint {str(path)!r}: {exc}") from None
    if runner.anchor is not None and data.get("anchor_optimizer_state_dict") is not None:
        runner.anchor.optimizer.load_state_dict(data["anchor_optimizer_state_dict"])
    if runner.pool is not None:
        runner.pool.load_state_dict(data["opponent_state"])
        if runner.pool.current is not None:
            runner.env.set_opponent(as_opponent(runner.pool.policy(runner.pool.current)))
    return data.get("infos") or {}
