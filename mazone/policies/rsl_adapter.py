"""rsl-rl :class:`~rsl_rl.env.VecEnv` over :class:`mazone.vector.VectorEnv`.

Rows: the engine's rows are ``world * num_learned + slot``. Without opponents every engine row is an
rsl-rl environment. With opponents (self-play against a pool) a fixed, seeded subset of rows is
driven by a frozen snapshot policy *inside* :meth:`MazoneVecEnv.step`; rsl-rl only ever sees the
trained rows, so opponent transitions never enter its rollout storage.

Per step (all batched, no Python loop over rows):
  - actions ``[num_envs, num_actions]`` are never modified: continuous actions are clamped into a
    new tensor (``[-1, 1]``), one-hot discrete actions become indices (``argmax``);
  - ``dones = terminated | truncated`` (the engine auto-respawns done rows; the returned
    observation of such a row is the new car's) and
    ``extras["time_outs"] = truncated & ~terminated``;
  - observation groups: ``"policy"`` ``[num_envs, F]``, ``"critic"``: the engine's ``critic_obs``
    ``[num_envs, Fc]`` (the policy features followed by privileged ones), and ``"action_mask"``
    (bool ``[num_envs, n]``) for discrete action spaces with a mask; all fresh tensors;
  - ``extras["log"]``: per finished episode 0/1 indicators ``Episode/success_rate``,
    ``Episode/collision_rate``, ``Episode/off_road_rate``, ``Episode/timeout_rate`` and
    ``Episode/length_s`` (so their mean over an iteration is the episode-weighted rate), and per
    row ``Traffic/mean_speed_mps`` and every raw reward term ``Reward/<term>``.

State tensors the runner may touch (``episode_length_buf``) are allocated once and updated in
place, because rollouts run under :func:`torch.inference_mode` and rebinding them there would make
them inference tensors.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from mazone.core.outcome import EVENT_NAMES
from mazone.policies.networks import ACTION_MASK_GROUP

OUTCOME_KEYS = {
    "arrived": "Episode/success_rate",
    "collision": "Episode/collision_rate",
    "off_road": "Episode/off_road_rate",
    "timeout": "Episode/timeout_rate",
}
SCRIPTED_ACTION_TYPES: tuple[str, ...] = ("continuous", "meta")
"""Action types whose opponent rows can run the scripted controller before :meth:`MazoneVecEnv.set_opponent`
(``mazone.VectorEnv.scripted_actions``); the others need an opponent policy first."""


OpponentPolicy = Callable[[torch.Tensor, "torch.Tensor | None"], torch.Tensor]
"""``(obs [M, F], action_mask [M, n] | None) -> engine actions`` for the ``M`` opponent rows
(float ``[M, A]`` for continuous, indices ``[M]`` for discrete), e.g. a bound
:meth:`mazone.policies.loader.Policy.act` with ``deterministic=False``."""


class MazoneVecEnv(VecEnv):
    """rsl-rl environment over a mazone ``VectorEnv`` (see the module docstring)."""

    def __init__(
        self,
        venv: object,
        opponent_fraction: float = 0.0,
        seed: int = 0,
    ) -> None:
        """Wrap ``venv`` and reset it with ``seed``.

        Args:
            venv: A :class:`mazone.vector.VectorEnv` (or anything with its interface).
            opponent_fraction: Fraction of the engine rows reserved for opponents, in ``[0, 1)``;
                the rows are chosen by a permutation seeded with ``seed``. Until
                :meth:`set_opponent` is called they run the scripted controller (action types
                :data:`SCRIPTED_ACTION_TYPES`; the others raise ``ValueError`` at the first step).
            seed: Engine reset seed and opponent-row selection seed.

        """
        if not 0.0 <= opponent_fraction < 1.0:
            raise ValueError(f"opponent_fraction must be in [0, 1), got {opponent_fraction}")
        self.venv = venv
        self.device = venv.device
        self.cfg = venv.config
        self.action_type = str(venv.action_type)
        self.discrete = venv.num_actions is not None
        self.num_actions = int(venv.num_actions if self.discrete else venv.action_dim)
        self.max_episode_length = int(venv.max_steps)
        self.dt = float(venv.dt)
        rows = int(venv.num_envs)
        num_opp = round(opponent_fraction * rows)
        if opponent_fraction > 0 and not 1 <= num_opp < rows:
            raise ValueError(
                f"opponent_fraction = {opponent_fraction} gives {num_opp} opponent rows out of "
                f"{rows}; need at least one opponent and one trained row"
            )
        if num_opp:
            g = torch.Generator().manual_seed(int(seed))
            perm = torch.randperm(rows, generator=g)
            self.opponent_rows = perm[:num_opp].sort().values.to(self.device)
            self.train_rows: torch.Tensor | None = perm[num_opp:].sort().values.to(self.device)
        else:
            self.opponent_rows = torch.zeros(0, dtype=torch.long, device=self.device)
            self.train_rows = None
        self.num_envs = rows - num_opp
        self.opponent: OpponentPolicy | None = None
        self.episode_length_buf = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
        self.reset(seed)

    def get_observations(self) -> TensorDict:
        """Current observation groups of the trained rows (fresh tensors)."""
        return self._groups(self._obs, self._critic, self._mask, self.train_rows)

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """Step every world once; see the module docstring for the semantics."""
        if actions.shape != (self.num_envs, self.num_actions):
            raise ValueError(
                f"actions must have shape ({self.num_envs}, {self.num_actions}), got {tuple(actions.shape)}"
            )
        engine_actions = self._to_engine(actions)
        if self.train_rows is not None:
            full = torch.empty(
                (self.venv.num_envs, *engine_actions.shape[1:]),
                dtype=engine_actions.dtype,
                device=self.device,
            )
            full[self.train_rows] = engine_actions
            full[self.opponent_rows] = self._opponent_actions()
            engine_actions = full
        obs, reward, terminated, truncated, info = self.venv.step(engine_actions)
        self._obs, self._critic = obs, info["critic_obs"]
        self._mask = info.get("action_mask") if self.discrete else None
        rows = self.train_rows
        sel = (lambda t: t) if rows is None else (lambda t: t[rows])
        term, trunc = sel(terminated), sel(truncated)
        dones = term | trunc
        self.episode_length_buf.copy_(torch.where(dones, 0, sel(info["episode_length"])))
        extras = {
            "time_outs": trunc & ~term,
            "log": self._log(
                dones,
                sel(info["event"]),
                sel(info["episode_length"]),
                sel(info["speed"]),
                {k: sel(v) for k, v in info["reward_terms"].items()},
            ),
        }
        groups = self._groups(self._obs, self._critic, self._mask, rows)
        return groups, sel(reward).float(), dones, extras

    @property
    def num_opponents(self) -> int:
        """Engine rows driven by the opponent policy."""
        return int(self.opponent_rows.numel())

    def set_opponent(self, policy: OpponentPolicy | None) -> None:
        """Drive the opponent rows with ``policy`` (``None``: the scripted controller, for the
        action types in :data:`SCRIPTED_ACTION_TYPES`)."""
        if policy is not None and self.num_opponents == 0:
            raise ValueError("this environment has no opponent rows (opponent_fraction = 0)")
        if policy is None and self.num_opponents and self.venv.action_type not in SCRIPTED_ACTION_TYPES:
            raise ValueError(
                f"set_opponent(None) means the scripted controller, which has no actions for action_type "
                f"{self.venv.action_type!r} (only {list(SCRIPTED_ACTION_TYPES)}): give an opponent policy"
            )
        self.opponent = policy

    @property
    def supports_state(self) -> bool:
        """Whether the engine can save and restore its state (``venv.state_dict()``)."""
        return hasattr(self.venv, "state_dict") and hasattr(self.venv, "load_state_dict")

    def state_dict(self) -> dict | None:
        """Adapter and engine state for an exact resume; ``None`` if the engine cannot save it."""
        if not self.supports_state:
            return None
        return {
            "venv": self.venv.state_dict(),
            "episode_length_buf": self.episode_length_buf.clone(),
        }

    def reset(self, seed: int) -> None:
        """Reset every world with ``seed`` (new cars in every row)."""
        self._obs = self.venv.reset(seed=int(seed))
        self._critic = self.venv.critic_observation()
        self._mask = self._engine_mask()
        self.episode_length_buf.zero_()

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` (engine state, current observations, episode lengths)."""
        self.venv.load_state_dict(state["venv"])
        self.episode_length_buf.copy_(state["episode_length_buf"])
        self._obs = self.venv.observation()
        self._critic = self.venv.critic_observation()
        self._mask = self._engine_mask()

    def _engine_mask(self) -> torch.Tensor | None:
        if not self.discrete:
            return None
        getter = getattr(self.venv, "action_mask", None)
        return getter() if callable(getter) else None

    def _to_engine(self, actions: torch.Tensor) -> torch.Tensor:
        if self.discrete:
            return actions.argmax(dim=-1)
        return actions.clamp(-1.0, 1.0)

    def _opponent_actions(self) -> torch.Tensor:
        if self.opponent is None:
            if self.venv.action_type not in SCRIPTED_ACTION_TYPES:
                raise ValueError(
                    f"the opponent rows have no policy and action_type {self.venv.action_type!r} has no scripted "
                    f"actions (only {list(SCRIPTED_ACTION_TYPES)}): call set_opponent(policy) before step()"
                )
            return self.venv.scripted_actions()[self.opponent_rows]
        obs = self._obs[self.opponent_rows]
        mask = None if self._mask is None else self._mask[self.opponent_rows]
        return self.opponent(obs, mask)

    def _groups(
        self,
        obs: torch.Tensor,
        critic: torch.Tensor,
        mask: torch.Tensor | None,
        rows: torch.Tensor | None,
    ) -> TensorDict:
        policy = obs if rows is None else obs[rows]
        priv = critic if rows is None else critic[rows]
        data = {
            "policy": policy.clone() if rows is None else policy,
            "critic": priv.clone() if rows is None else priv,
        }
        if self.discrete:
            if mask is None:
                mask_rows = torch.ones(policy.shape[0], self.num_actions, dtype=torch.bool, device=self.device)
            else:
                mask_rows = mask.clone() if rows is None else mask[rows]
            data[ACTION_MASK_GROUP] = mask_rows
        return TensorDict(data, batch_size=[policy.shape[0]], device=self.device)

    def _log(
        self,
        dones: torch.Tensor,
        event: torch.Tensor,
        length: torch.Tensor,
        speed: torch.Tensor,
        terms: dict[str, torch.Tensor],
    ) -> dict[str, torch.Tensor]:
        finished = event[dones]
        log = {key: (finished == EVENT_NAMES.index(name)).float() for name, key in OUTCOME_KEYS.items()}
        log["Episode/length_s"] = length[dones].float() * self.dt
        log["Traffic/mean_speed_mps"] = speed.float()
        for name, value in terms.items():
            log[f"Reward/{name}"] = value.float()
        return log
