"""``mazone.vector_env``: the batched front-end (torch tensors, per-slot auto-respawn).

Rows are ``world * num_learned + slot``. When a learned car finishes (collision, off road, arrival or
timeout) a new car enters its slot in the same step, so every row always holds a live car: the
returned observation of a done row is the new car's, and the finished car's last observation is in
``info["final_observation"]``.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import torch

from mazone.core.world import ACCEL_RANGE, EVENT_NAMES, STEER_RANGE, World
from mazone.scenarios.config import ScenarioConfig, load_toml, make_config


def resolve_config(scenario: str | ScenarioConfig, **config: Any) -> ScenarioConfig:
    """A scenario name (plus keyword config), a TOML path, or a config object -> validated config."""
    if isinstance(scenario, ScenarioConfig):
        return scenario.replace(**config) if config else scenario
    if isinstance(scenario, str) and scenario.endswith(".toml"):
        _, cfg = load_toml(scenario)
        return cfg.replace(**config) if config else cfg
    return make_config(scenario, **config)


def check_actions(actions: torch.Tensor, rows: int, dim: int) -> None:
    """Raise ``ValueError`` for an action tensor of the wrong shape or with NaN/inf entries."""
    if not isinstance(actions, torch.Tensor):
        raise ValueError(f"actions must be a torch.Tensor of shape ({rows}, {dim}), got {type(actions).__name__}")
    if tuple(actions.shape) != (rows, dim):
        raise ValueError(f"actions must have shape ({rows}, {dim}), got {tuple(actions.shape)}")
    if not bool(torch.isfinite(actions).all()):
        bad = (~torch.isfinite(actions)).any(-1).nonzero().flatten()[:5].tolist()
        raise ValueError(f"actions contain NaN or inf (rows {bad}...)")


class VectorEnv:
    """``num_worlds`` worlds stepped as one batch; see the module docstring.

    Args:
        scenario: ``"intersection"``, ``"highway"``, a ``.toml`` scenario file or a config object.
        num_worlds: number of worlds ``W``.
        device: torch device (``"cpu"``, ``"cuda"``).
        seed: seed of the first :meth:`reset` when it is given none.
        final_observation: compute ``info["final_observation"]`` (costs one extra observation
            pass on steps where a car finishes).
        **config: scenario config keys (see :mod:`mazone.scenarios.config`).
    """

    def __init__(
        self,
        scenario: str | ScenarioConfig,
        num_worlds: int = 1,
        device: str | torch.device = "cpu",
        seed: int | None = None,
        final_observation: bool = True,
        **config: Any,
    ) -> None:
        self.config = resolve_config(scenario, **config)
        if self.config.num_learned < 0:
            raise ValueError("num_learned must be >= 0")
        self.scenario = self.config.scenario
        self.world = World(self.config, num_worlds, device, seed=0 if seed is None else seed)
        self._seed = seed
        self.device = self.world.device
        self.num_worlds = num_worlds
        self.num_learned = self.config.num_learned
        self.num_envs = num_worlds * self.num_learned
        spec = self.world.spec
        self.feature_names = spec.names
        self.critic_feature_names = spec.critic_names
        self.observation_layout = dict(spec.layout)
        self.feature_low = spec.low.copy()
        self.feature_high = spec.high.copy()
        self.obs_dim = spec.size
        self.critic_obs_dim = len(spec.critic_names)
        self.action_type = self.config.action_type
        self.action_dim = 2
        self.num_actions = None
        self.max_steps = self.config.max_steps
        self.dt = self.config.dt
        self.reward_weights = dict(self.world.weights)
        self.single_observation_space = gymnasium.spaces.Box(-1.0, 1.0, (self.obs_dim,), np.float32)
        self.single_action_space = gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.final_observation = final_observation
        self._ready = False
        self._raw: torch.Tensor | None = None

    # ----------------------------------------------------------------- helpers
    def _flat(self, x: torch.Tensor) -> torch.Tensor:
        return x.reshape(self.num_envs, *x.shape[2:])

    def _observe(self) -> tuple[torch.Tensor, torch.Tensor]:
        obs, raw, critic, ids = self.world.observe()
        self._raw, self._ids = raw, ids
        self._critic = torch.cat([obs, critic], -1)
        return self._flat(obs), self._flat(self._critic)

    # ----------------------------------------------------------------- API
    def reset(self, seed: int | None = None) -> torch.Tensor:
        """Start every world afresh; returns the observations ``[N, F]``."""
        if seed is None:
            seed = self._seed
            self._seed = None
        self.world.reset(seed=seed)
        self._ready = True
        obs, _ = self._observe()
        return obs

    def observation(self) -> torch.Tensor:
        """Current observations ``[N, F]`` (a fresh tensor)."""
        self._require_reset()
        return self._observe()[0]

    def critic_observation(self) -> torch.Tensor:
        """Current critic observations ``[N, Fc]``: the observation plus privileged features."""
        self._require_reset()
        return self._flat(self._critic).clone()

    def raw_observation(self) -> torch.Tensor:
        """Current observations in physical units (before normalisation) ``[N, F]``."""
        self._require_reset()
        assert self._raw is not None
        return self._flat(self._raw).clone()

    def neighbor_ids(self) -> torch.Tensor:
        """Vehicle ids in each neighbour slot of the current observation ``[N, K]`` (-1: empty)."""
        self._require_reset()
        return self._flat(self._ids).clone()

    def vehicle_ids(self) -> torch.Tensor:
        """Vehicle id of the car in each row ``[N]``."""
        return self._flat(self.world.state.vid[:, : self.num_learned]).clone()

    def scripted_actions(self) -> torch.Tensor:
        """The scripted controller's actions for every row ``[N, 2]`` (the ``scripted`` baseline)."""
        self._require_reset()
        return self._flat(self.world.scripted_learned_actions())

    def baseline_observation(self, kind: str = "empty_road") -> torch.Tensor:
        """Attribution baseline ``[F]``: ``"empty_road"`` (the highway paper's: ego at the speed limit,
        centred on its lane, zero acceleration and steering, no other vehicles, nothing to yield to)
        or ``"zeros"``."""
        if kind == "zeros":
            return torch.zeros(self.obs_dim, device=self.device)
        if kind != "empty_road":
            raise ValueError(f"baseline kind must be 'empty_road' or 'zeros' (got {kind!r})")
        raw = np.zeros(self.obs_dim, dtype=np.float32)
        names = list(self.feature_names)
        limit = float(self.world.routes.speed_limit.max())
        raw[names.index("ego_speed")] = limit
        raw[names.index("ego_speed_limit")] = limit
        raw[names.index("ego_heading_err_cos")] = 1.0
        raw[names.index("ego_dist_to_goal")] = 100.0
        raw[names.index("road_dist_to_stop_line")] = 100.0
        spacing, k = self.config.lookahead_spacing, 1
        while f"route_{k}_x" in names:
            raw[names.index(f"route_{k}_x")] = k * spacing
            k += 1
        raw[names.index("route_straight")] = 1.0
        obs = self.world.observer.normalize(torch.as_tensor(raw, device=self.device))
        for j in range(self.config.num_neighbors):
            sl = self.observation_layout[f"neighbor_{j}"]
            obs[sl] = 0.0
            obs[sl.start] = -1.0
        return obs

    def _require_reset(self) -> None:
        if not self._ready:
            raise RuntimeError("call reset() before using the environment")

    def step(
        self, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, dict[str, Any]]:
        """Advance every world by ``dt``.

        Args:
            actions: ``[N, 2]`` continuous actions ``[acceleration, steering]`` in ``[-1, 1]``
                (values outside are clipped, as highway-env's ``ContinuousAction`` does; a wrong
                shape or NaN/inf raises ``ValueError``). Never modified.

        Returns:
            ``(obs [N, F], reward [N], terminated [N], truncated [N], info)``; see
            ``docs/engine_api.md`` for ``info``.
        """
        self._require_reset()
        check_actions(actions, self.num_envs, self.action_dim)
        a = actions.to(self.device, torch.float32).clamp(-1.0, 1.0).view(self.num_worlds, self.num_learned, 2)
        accel = a[..., 0] * ACCEL_RANGE[1]
        steer = a[..., 1] * STEER_RANGE[1]
        res = self.world.step(accel, steer)
        done = res.terminated | res.truncated
        any_done = bool(done.any())
        final = None
        if any_done and self.final_observation:
            final = self.world.observe()[0]
        if any_done:
            self.world.spawn_learned(done)
        obs, critic = self._observe()
        info = {
            "reward_terms": {k: self._flat(v) for k, v in res.terms.items()},
            "event": self._flat(res.event),
            "final_observation": self._flat(final) if final is not None else obs.clone(),
            "critic_obs": critic,
            "speed": self._flat(res.speed),
            "episode_length": self._flat(res.episode_length),
            "action_mask": None,
        }
        return obs, self._flat(res.reward), self._flat(res.terminated), self._flat(res.truncated), info

    def event_names(self) -> tuple[str, ...]:
        return EVENT_NAMES
