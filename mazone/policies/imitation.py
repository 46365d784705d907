"""DAgger warm start: the shared policy imitates the scripted controller before PPO takes over.

The scripted controller (IDM, route following and the right-of-way logic of :mod:`mazone.core.control`)
is an expert that is available in every state: the engine computes its command for every learned
slot each step (:meth:`mazone.vector.VectorEnv.scripted_actions`). DAgger (Ross et al., 2011) uses
that: in iteration 0 the expert drives; from then on the *policy* drives (continuous: its mean action
plus Gaussian noise of std ``imitation_noise``; discrete: its most likely action, or with
probability ``imitation_noise`` a sample of its distribution), so that the states a slightly
perturbed policy reaches are labelled too and every visited state is labelled with the
expert's command. The actor's mean is regressed onto the labels over a buffer of the most recent
iterations (mean squared error in action units; the log std is left at ``init_std`` for PPO's
exploration) while the critic is fitted to the GAE(lambda) returns of the policy's own rollouts, so
that PPO starts with a value function that matches its policy. PPO then fine-tunes both on the
training reward.

Everything runs on rsl-rl's own actor and critic modules (:attr:`rsl_rl.algorithms.PPO.actor`,
``.critic``), their observation normalizers included, through the rsl-rl adapter; the rollouts are
seeded like the rest of the run. Experts exist for ``continuous`` actions (the scripted command
itself) and ``meta`` actions (:meth:`mazone.core.actions.meta.MetaActions.expert`: MOBIL lane choice and
the target speed nearest to where the scripted command leads); for ``meta`` the policy's own
loss is the cross-entropy of its logits.
"""

from __future__ import annotations

import math
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import torch
from rsl_rl.algorithms import PPO
from tensordict import TensorDict

from mazone.policies.checkpoint import save_atomic
from mazone.policies.config import TrainConfig
from mazone.policies.networks import PolicyModel
from mazone.policies.optim import adam
from mazone.policies.rsl_adapter import OUTCOME_KEYS, MazoneVecEnv
from mazone.policies.stats import EpisodeStats


class TrainingRun(Protocol):
    """What the imitation phases use of the training runner
    (:class:`mazone.policies.runner.SelfPlayRunner`): its config, env, PPO modules and statistics."""

    train_config: TrainConfig
    env: MazoneVecEnv
    alg: PPO
    stats: EpisodeStats


EXPERT_ACTION_TYPES = ("continuous", "meta")
"""Action types whose scripted expert exists (:meth:`mazone.vector.VectorEnv.scripted_actions`)."""


def dagger(runner: TrainingRun, log: Callable[[str], None] = print) -> list[dict[str, float]]:
    """Run ``cfg.imitation_iterations`` DAgger iterations on ``runner``'s actor and critic.

    Args:
        runner: A :class:`mazone.policies.runner.SelfPlayRunner` (its env, PPO modules and stats).
        log: Receives one line per iteration.

    Returns:
        One record per iteration (rates, losses, timings).
    """
    return Dagger(runner).run(log)


class Dagger:
    """The DAgger phase as a resumable object: :meth:`run` continues from :attr:`iteration`, and
    :meth:`state_dict` holds everything the next iteration depends on besides the runner's own
    state (modules, engine, RNG, episode stats): the iteration count, the Adam state and the
    labelled states of the last ``imitation_buffer`` iterations (the actor's input groups only)."""

    def __init__(self, runner: TrainingRun) -> None:
        self.runner = runner
        self.cfg = runner.train_config
        self.env = env = runner.env
        if env.action_type not in EXPERT_ACTION_TYPES:
            raise ValueError(
                f"imitation_iterations > 0 needs an action type with a scripted expert {list(EXPERT_ACTION_TYPES)}; "
                f"this run has action_type {env.action_type!r}"
            )
        alg = runner.alg
        self.actor, self.critic = alg.actor, alg.critic
        self.params = list(self.actor.parameters()) + list(self.critic.parameters())
        self.optimizer = adam(self.params, self.cfg.imitation_learning_rate)
        self.buffer: list[tuple[TensorDict, torch.Tensor]] = []
        self.buffer_iterations: list[int] = []
        """The DAgger iteration each buffer entry comes from."""
        self.iteration = 0
        """DAgger iterations done."""
        self.records: list[dict[str, float]] = []

    @property
    def done(self) -> bool:
        return self.iteration >= self.cfg.imitation_iterations

    def run(
        self, log: Callable[[str], None] = print, after_iteration: Callable[[], None] | None = None
    ) -> list[dict[str, float]]:
        """The remaining iterations; ``after_iteration`` is called after each (e.g. a checkpoint).
        Returns the records of the iterations this call ran."""
        self.records = []
        obs = self.env.get_observations()
        while not self.done:
            obs, record = self._iteration(obs)
            self.iteration += 1
            self.records.append(record)
            rate = {
                e: format(v, "6.1%") if math.isfinite(v := record.get(key, math.nan)) else "-".rjust(6)
                for e, key in OUTCOME_KEYS.items()
            }  # "-" where no episode finished (nan), as the PPO lines
            log(
                f"imitation {self.iteration:>3}/{self.cfg.imitation_iterations} | "
                f"{'expert' if record['expert_drives'] else 'policy'} drives | "
                f"bc {record['bc_loss']:.4f} | value {record['value_loss']:.3f} | success {rate['arrived']} | "
                f"collision {rate['collision']} | off-road {rate['off_road']} | "
                f"episodes {int(record['episodes']):>6}"
            )
            if after_iteration is not None:
                after_iteration()
        return self.records

    def _iteration(self, obs: TensorDict) -> tuple[TensorDict, dict[str, float]]:
        cfg, env, runner, actor, critic = self.cfg, self.env, self.runner, self.actor, self.critic
        it, steps, gamma, lam = self.iteration, cfg.num_steps_per_env, cfg.gamma, cfg.lam
        start = time.perf_counter()
        expert_drives = it == 0
        if it > 0 and cfg.imitation_reset_interval and it % cfg.imitation_reset_interval == 0:
            # Episodes in flight are dropped (not counted); the reset seed is a function of the run's.
            with torch.inference_mode():  # the engine's state lives in inference mode, as in the rollouts
                env.reset(seed=cfg.seed + RESET_SEED_OFFSET + it)
                runner.stats.returns.zero_()
                obs = env.get_observations()
        obs_buf, expert_buf, rew_buf, done_buf, val_buf = [], [], [], [], []
        with torch.inference_mode():
            for _ in range(steps):
                expert = _expert_actions(env)
                if expert_drives:
                    actions = _one_hot(expert, env) if env.discrete else expert
                elif env.discrete:
                    # The policy's choice; with probability imitation_noise a sample of its distribution.
                    greedy = actor(obs)
                    sample = actor(obs, stochastic_output=True)
                    explore = torch.rand(greedy.shape[0], 1, device=greedy.device) < cfg.imitation_noise
                    actions = torch.where(explore, sample, greedy)
                else:
                    mean = actor(obs)
                    actions = mean + cfg.imitation_noise * torch.randn_like(mean)
                value = critic(obs).squeeze(-1)
                val_buf.append(value)
                obs_buf.append(obs)
                expert_buf.append(expert)
                obs, rewards, dones, extras = env.step(actions)
                # Bootstrap time-outs with the value of the state before the step, as rsl-rl's PPO does.
                rew_buf.append(rewards + gamma * value * extras["time_outs"].float())
                done_buf.append(dones.float())
                runner.stats.step(rewards, dones, extras)
            last_value = critic(obs).squeeze(-1)
        collect = time.perf_counter() - start
        batch = torch.stack(obs_buf).clone().reshape(-1)
        labels = torch.stack(expert_buf).clone().reshape(-1, *expert_buf[0].shape[1:])
        returns = _gae_returns(
            torch.stack(rew_buf).clone(),
            torch.stack(done_buf).clone(),
            torch.stack(val_buf).clone(),
            last_value.clone(),
            gamma,
            lam,
        ).reshape(-1)
        actor.update_normalization(batch)
        critic.update_normalization(batch)
        # The buffer keeps the actor's input groups only (the critic fits this iteration's batch).
        self.buffer = (self.buffer + [(batch.select(*_actor_keys(actor, batch)), labels)])[-cfg.imitation_buffer :]
        self.buffer_iterations = (self.buffer_iterations + [it])[-cfg.imitation_buffer :]
        obs_all = torch.cat([b[0] for b in self.buffer]) if len(self.buffer) > 1 else self.buffer[0][0]
        lab_all = torch.cat([b[1] for b in self.buffer])
        bc_loss, v_loss = _fit(
            actor, self.optimizer, self.params, obs_all, lab_all, cfg.imitation_updates, cfg, critic, batch, returns
        )
        summary = runner.stats.summary()
        record = {
            "imitation_iteration": float(it + 1),
            "expert_drives": float(expert_drives),
            "bc_loss": bc_loss,
            "value_loss": v_loss,
            "collect_s": collect,
            "learn_s": time.perf_counter() - start - collect,
            **summary,
        }
        return obs, record

    def state_dict(self, store: Path | None = None) -> dict[str, Any]:
        """Plain data and tensors (a ``weights_only`` checkpoint can hold them).

        Args:
            store: a folder for the buffer (``OUT/dagger`` beside ``last.pt``): each buffered
                iteration's states go to a file of their own there, written once, and the state
                names the files (a checkpoint of a few MB a DAgger iteration instead of the whole
                buffer, about 100 MB for the intersection default). ``None``: the buffer is inline.
        """
        state: dict[str, Any] = {
            "iteration": self.iteration,
            "optimizer": self.optimizer.state_dict(),
            "buffer_iterations": list(self.buffer_iterations),
        }
        if store is None:
            state["buffer"] = [_entry(obs, labels) for obs, labels in self.buffer]
        else:
            state["buffer_files"] = [self._stored(store, k) for k in range(len(self.buffer))]
        return state

    def _stored(self, store: Path, k: int) -> str:
        name = f"batch_{self.buffer_iterations[k]:06d}.pt"
        if not (store / name).exists():  # each iteration's states are written once
            save_atomic(store / name, _entry(*self.buffer[k]))
        return name

    def prune(self, store: Path, state: dict[str, Any]) -> None:
        """Delete the files of ``store`` that ``state`` (the checkpoint just written) no longer
        names; the whole folder once the phase is done."""
        if not store.is_dir():
            return
        if self.done:
            shutil.rmtree(store, ignore_errors=True)
            return
        keep = set(state.get("buffer_files", ()))
        for f in store.glob("batch_*.pt"):
            if f.name not in keep:
                f.unlink(missing_ok=True)

    def load_state_dict(self, state: dict[str, Any], store: Path | None = None) -> None:
        """Restore :meth:`state_dict`; ``store``: the folder its ``buffer_files`` are in."""
        self.iteration = int(state["iteration"])
        self.optimizer.load_state_dict(state["optimizer"])
        if "buffer_files" in state:
            entries = [_load_entry(store, name) for name in state["buffer_files"]]
        else:
            entries = state["buffer"]
        device = self.cfg.device  # checkpoints are read onto the CPU
        self.buffer = [
            (
                TensorDict({k: v.to(device) for k, v in b["obs"].items()}, batch_size=[b["labels"].shape[0]]),
                b["labels"].to(device),
            )
            for b in entries
        ]
        self.buffer_iterations = [int(i) for i in state["buffer_iterations"]]


BUFFER_DIR = "dagger"
"""Folder beside a DAgger-phase checkpoint that holds its buffer (:meth:`Dagger.state_dict`)."""


def _entry(obs: TensorDict, labels: torch.Tensor) -> dict[str, Any]:
    return {"obs": {k: v for k, v in obs.items()}, "labels": labels}


def _load_entry(store: Path | None, name: str) -> dict[str, Any]:
    path = (store or Path(".")) / name
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ValueError(
            f"DAgger buffer file {str(path)!r} is missing: a checkpoint written during the DAgger phase "
            f"needs the {BUFFER_DIR}/ folder beside it"
        ) from None
    except Exception as exc:  # noqa: BLE001 - any loader failure on a damaged file
        raise ValueError(f"DAgger buffer file {str(path)!r} could not be read: {type(exc).__name__}: {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("obs"), dict) or "labels" not in data:
        raise ValueError(f"DAgger buffer file {str(path)!r} is not one")
    return data


def _actor_keys(actor: PolicyModel, obs: TensorDict) -> list[str]:
    """The observation groups the actor reads (:func:`_actor_input`)."""
    return [k for k in obs.keys() if k in actor.obs_groups or k == "action_mask"]


class Anchor:
    """Behaviour-cloning anchor during PPO (``imitation_anchor_updates`` > 0).

    Every PPO rollout state is labelled with the expert's action; after rsl-rl's PPO update the
    actor takes ``imitation_anchor_updates`` regression steps towards those labels (DAgger on
    PPO's own states), which keeps the policy at the expert's right-of-way behaviour while PPO
    improves it on the training reward (the augmented policy gradient of Rajeswaran et al.,
    2018, as alternating steps).
    """

    def __init__(self, runner: TrainingRun) -> None:
        self.cfg = runner.train_config
        self.env = runner.env
        self.actor = runner.alg.actor
        if self.env.action_type not in EXPERT_ACTION_TYPES:
            raise ValueError(
                f"imitation_anchor_updates > 0 needs an action type with a scripted expert "
                f"{list(EXPERT_ACTION_TYPES)}; this run has action_type {self.env.action_type!r}"
            )
        self.params = list(self.actor.parameters())
        self.optimizer = adam(self.params, self.cfg.imitation_learning_rate)
        self.obs: list[TensorDict] = []
        self.labels: list[torch.Tensor] = []

    def record(self, obs: TensorDict) -> None:
        """Store a rollout state and the expert's action in it (call before ``env.step``)."""
        self.obs.append(obs)
        self.labels.append(_expert_actions(self.env))

    def update(self) -> float:
        """The regression steps on this iteration's states; returns the mean loss."""
        keys = _actor_keys(self.actor, self.obs[0])
        batch = torch.stack([o.select(*keys) for o in self.obs]).clone().reshape(-1)
        labels = torch.stack(self.labels).clone().reshape(-1, *self.labels[0].shape[1:])
        self.obs.clear()
        self.labels.clear()
        loss, _ = _fit(
            self.actor, self.optimizer, self.params, batch, labels, self.cfg.imitation_anchor_updates, self.cfg
        )
        return loss


def _bc_loss(out: torch.Tensor, labels: torch.Tensor, weight: torch.Tensor | None = None) -> torch.Tensor:
    """Cross-entropy of masked logits (discrete labels; ``weight`` per class) or squared error of
    the tanh mean."""
    if labels.dtype == torch.long:
        return torch.nn.functional.cross_entropy(out, labels, weight=weight)
    return (out - labels).pow(2).sum(-1).mean()


def class_weights(labels: torch.Tensor, n: int, power: float) -> torch.Tensor | None:
    """Cross-entropy class weights ``[n]`` proportional to ``frequency ** -power`` of ``labels``
    (``None`` for ``power`` 0 or continuous labels); a class that does not occur gets weight 0, and
    the weights average to 1 over the samples (the loss keeps its scale)."""
    if power == 0.0 or labels.dtype != torch.long:
        return None
    counts = torch.bincount(labels.reshape(-1), minlength=n).float()
    w = torch.where(counts > 0, counts.clamp(min=1.0).pow(-power), torch.zeros_like(counts))
    return w * counts.sum() / (w * counts).sum()


def _expert_actions(env: MazoneVecEnv) -> torch.Tensor:
    """The scripted controller's continuous actions for the trained rows ``[num_envs, 2]``."""
    expert = env.venv.scripted_actions()
    rows = env.train_rows
    return expert if rows is None else expert[rows]


def _one_hot(index: torch.Tensor, env: MazoneVecEnv) -> torch.Tensor:
    """Discrete expert indices ``[N]`` -> the one-hot rows rsl-rl actions have ``[N, n]``."""
    return torch.nn.functional.one_hot(index, env.num_actions).float()


RESET_SEED_OFFSET = 1_000_003
"""``imitation_reset_interval``: the world reset before DAgger iteration ``i`` uses seed
``cfg.seed + RESET_SEED_OFFSET + i``."""


def _actor_input(actor: PolicyModel, obs: TensorDict) -> tuple[torch.Tensor, torch.Tensor | None]:
    """``(x [N, F], action_mask [N, n] or None)``: the actor's input columns of a batch."""
    x = torch.cat([obs[g] for g in actor.obs_groups], dim=-1)
    mask = obs["action_mask"] if "action_mask" in obs.keys() else None
    return x, mask


def _gae_returns(
    rewards: torch.Tensor,
    dones: torch.Tensor,
    values: torch.Tensor,
    last_value: torch.Tensor,
    gamma: float,
    lam: float,
) -> torch.Tensor:
    """GAE(lambda) value targets ``[T, N]`` (the recursion of rsl-rl's rollout storage)."""
    advantage = torch.zeros_like(last_value)
    out = torch.empty_like(values)
    next_value = last_value
    for t in range(rewards.shape[0] - 1, -1, -1):  # over time steps, batched over rows
        not_done = 1.0 - dones[t]
        delta = rewards[t] + gamma * next_value * not_done - values[t]
        advantage = delta + gamma * lam * not_done * advantage
        out[t] = advantage + values[t]
        next_value = values[t]
    return out


def _fit(
    actor: PolicyModel,
    optimizer: torch.optim.Optimizer,
    params: list[torch.nn.Parameter],
    obs_all: TensorDict,
    lab_all: torch.Tensor,
    updates: int,
    cfg: TrainConfig,
    critic: torch.nn.Module | None = None,
    batch: TensorDict | None = None,
    returns: torch.Tensor | None = None,
) -> tuple[float, float]:
    """``updates`` Adam steps on random mini-batches of ``imitation_batch_size``: actor output ->
    expert labels ``lab_all`` of ``obs_all``, and (with ``critic``) critic -> ``returns`` of
    ``batch``. Returns the mean losses of the steps (value loss 0 without a critic)."""
    n_bc = lab_all.shape[0]
    size = cfg.imitation_batch_size
    bc_sum = v_sum = 0.0
    # The actor's columns once (not the critic group and a concatenation per mini-batch).
    x_all, mask_all = _actor_input(actor, obs_all)
    weight = None
    if lab_all.dtype == torch.long and cfg.imitation_class_balance:
        with torch.no_grad():
            n_out = int(actor.actor_output(x_all[:1], None if mask_all is None else mask_all[:1]).shape[-1])
        weight = class_weights(lab_all, n_out, cfg.imitation_class_balance)
    for _ in range(updates):
        i_bc = torch.randint(n_bc, (min(size, n_bc),), device=lab_all.device)
        mask = None if mask_all is None else mask_all[i_bc]
        out = actor.actor_output(x_all[i_bc], mask)
        loss = bc = _bc_loss(out, lab_all[i_bc], weight)
        if critic is not None:
            assert batch is not None and returns is not None
            n_v = returns.shape[0]
            i_v = torch.randint(n_v, (min(size, n_v),), device=returns.device)
            v = (critic(batch[i_v]).squeeze(-1) - returns[i_v]).pow(2).mean()
            loss = bc + cfg.value_loss_coef * v
            v_sum += float(v.detach())
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
        optimizer.step()
        bc_sum += float(bc.detach())
    return bc_sum / updates, v_sum / updates
