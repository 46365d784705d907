"""``mazone.vector_env``: the batched front-end (torch tensors, per-slot auto-respawn).

Rows are ``world * num_learned + slot``. When a learned car finishes (collision, off road, arrival or
timeout) a new car enters its slot in the same step, so every row always holds a live car: the
returned observation of a done row is the new car's, and the finished car's last observation is in
``info["final_observation"]``.
"""

from __future__ import annotations

import json
import os
from typing import Any, ClassVar

import gymnasium
import numpy as np
import torch

from mazone.core.config import ScenarioConfig
from mazone.core.observation.highway_paper import HighwayPaperSet
from mazone.core.outcome import EVENT_NAMES
from mazone.core.variant import Variant
from mazone.core.world import World
from mazone.scenarios.config import load_toml
from mazone.scenarios.registry import build_scenario, get


def resolve_config(scenario: str | os.PathLike | ScenarioConfig, **config: Any) -> ScenarioConfig:
    """A scenario name (plus keyword config), a TOML path (a ``str`` ending in ``.toml``, any
    case, or a path object), or a config object -> validated config."""
    if isinstance(scenario, ScenarioConfig):
        return scenario.replace(**config) if config else scenario
    if isinstance(scenario, os.PathLike) or (isinstance(scenario, str) and scenario.lower().endswith(".toml")):
        _, cfg = load_toml(os.fspath(scenario))
        return cfg.replace(**config) if config else cfg
    if not isinstance(scenario, str):
        raise ValueError(
            f"scenario must be a scenario name, a TOML file path or a ScenarioConfig, got {type(scenario).__name__}"
        )
    return get(scenario).config.from_dict(config)


def _clone(x: Any) -> Any:
    return {k: v.clone() for k, v in x.items()} if isinstance(x, dict) else x.clone()


def baseline_observation(world: World, variant: Variant, kind: str = "empty_road") -> torch.Tensor:
    """Attribution baseline ``[F]`` of an observation set.

    ``"empty_road"`` is the highway paper's: the ego at the speed limit, centred on its lane, with
    zero acceleration and steering, a straight route ahead, no other vehicles and nothing to yield
    to (for the ``default`` and ``highway_paper`` sets); ``"zeros"`` is all zeros.
    """
    cfg, spec = world.cfg, variant.obs_set.spec
    if kind == "zeros":
        return torch.zeros(spec.size, device=world.device)
    if kind != "empty_road":
        raise ValueError(f"baseline kind must be 'empty_road' or 'zeros' (got {kind!r})")
    if isinstance(variant.obs_set, HighwayPaperSet):
        return variant.obs_set.baseline()
    if cfg.observation != "default":
        raise ValueError(
            f"the 'empty_road' baseline exists for observation 'default' and 'highway_paper' "
            f"(this env has {cfg.observation!r}); use 'zeros'"
        )
    obs_set = variant.obs_set
    command = list(getattr(obs_set, "_command", []))  # the action adapter's command group, appended last
    names = list(spec.names)[: spec.size - len(command)]
    raw = np.zeros(len(names), dtype=np.float32)
    limit = float(world.routes.speed_limit.max())
    raw[names.index("ego_speed")] = limit
    raw[names.index("ego_speed_limit")] = limit
    raw[names.index("ego_heading_err_cos")] = 1.0
    raw[names.index("ego_dist_to_goal")] = 100.0
    raw[names.index("road_dist_to_stop_line")] = 100.0
    k = 1
    while f"route_{k}_x" in names:
        raw[names.index(f"route_{k}_x")] = k * cfg.lookahead_spacing
        k += 1
    raw[names.index("route_straight")] = 1.0
    obs = world.observer.normalize(torch.as_tensor(raw, device=world.device))
    for j in range(cfg.num_neighbors):
        sl = spec.layout[f"neighbor_{j}"]
        obs[sl] = 0.0
        obs[sl.start] = -1.0
    if command:  # the command at the speed limit, no lane change (as the highway paper's baseline)
        obs = torch.cat([obs, obs_set.command_baseline(limit)])
    return obs


CONFIG_KEY = "__config__"
"""The entry of :meth:`VectorEnv.state_dict` that records the config the state belongs to."""


class VectorEnv:
    """``num_worlds`` worlds stepped as one batch; see the module docstring.

    Args:
        scenario: a registered scenario name (:func:`mazone.scenarios.registry.scenario_names`), a
            ``.toml`` scenario file or a config object.
        num_worlds: number of worlds ``W``.
        device: torch device (``"cpu"``, ``"cuda"``).
        seed: seed of the first :meth:`reset` when it is given none.
        final_observation: compute ``info["final_observation"]`` (costs one extra observation
            pass on steps where a car finishes); ``False``: ``info["final_observation"]`` is ``None``.
        **config: scenario config keys (see :mod:`mazone.scenarios.config`).
    """

    state_fields: ClassVar[tuple[str, ...]] = ("world", "variant", "_critic", "_ids", "_raw", "_ready", "_seed")
    """The engine state :meth:`state_dict` saves (:mod:`mazone.core.snapshot`)."""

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
        self.world = World(
            self.config, num_worlds, device, seed=0 if seed is None else seed, scenario=build_scenario(self.config)
        )
        self.variant = Variant(self.world)
        self._seed = seed
        self.device = self.world.device
        self.num_worlds = self.world.num_worlds
        self.num_learned = self.config.num_learned
        self.num_envs = self.num_worlds * self.num_learned
        obs_set = self.variant.obs_set
        spec = obs_set.spec
        self.observation_kind = obs_set.kind
        """``"vector"`` (obs ``[N, F]``), ``"image"`` (``[N, C, H, W]``) or ``"dict"`` (``{"vector", "bev"}``)."""
        self.feature_names = spec.names
        self.critic_feature_names = spec.critic_names if obs_set.kind == "vector" else self.world.spec.critic_names
        self.observation_layout = dict(spec.layout)
        self.feature_low = spec.low.copy()
        self.feature_high = spec.high.copy()
        self.obs_dim = spec.size if obs_set.kind != "image" else int(np.prod(obs_set.image_shape))
        self.critic_obs_dim = len(self.critic_feature_names)
        adapter = self.variant.actions
        self.action_type = self.config.action_type
        self.action_dim = adapter.action_dim
        self.num_actions = adapter.num_actions
        self.action_names = self.variant.action_names
        self.max_steps = self.config.max_steps
        self.dt = self.config.dt
        self.reward_term_names = self.variant.term_names
        """Terms in ``info["reward_terms"]``: the engine's five plus every weighted seed-paper term."""
        self.reward_weights = {k: self.world.weights[k] for k in self.reward_term_names}
        vec = gymnasium.spaces.Box(-1.0, 1.0, (spec.size,), np.float32)
        if obs_set.kind == "vector":
            self.single_observation_space: gymnasium.Space = vec
        else:
            assert obs_set.image_shape is not None
            img = gymnasium.spaces.Box(0.0, 1.0, obs_set.image_shape, np.float32)
            both = gymnasium.spaces.Dict(vector=vec, bev=img)
            self.single_observation_space = img if obs_set.kind == "image" else both
        self.single_action_space = adapter.space
        if not isinstance(final_observation, bool):
            raise ValueError(f"final_observation must be a bool (got {final_observation!r})")
        self.final_observation = final_observation
        self._ready = False
        # The last observation's raw features, critic extras and neighbour ids (None before the
        # first reset; a state_dict() of a reset env loads into a fresh one, reset or not).
        self._raw: torch.Tensor | None = None
        self._critic: torch.Tensor | None = None
        self._ids: torch.Tensor | None = None

    # ----------------------------------------------------------------- helpers
    def _flat(self, x: Any) -> Any:
        if isinstance(x, dict):
            return {k: self._flat(v) for k, v in x.items()}
        return x.reshape(self.num_envs, *x.shape[2:])

    def _observe(self) -> tuple[Any, torch.Tensor]:
        obs, raw, critic, ids = self.variant.observe()
        self._raw, self._ids = raw, ids
        self._critic = critic
        return self._flat(obs), self._flat(self._critic)

    def action_mask(self) -> torch.Tensor | None:
        """Allowed actions ``[N, num_actions]`` (bool) in the current state, or ``None`` when the
        action type has no mask (only ``maneuver`` has one)."""
        self._require_reset()
        mask = self.variant.action_mask()
        return None if mask is None else self._flat(mask)

    # ----------------------------------------------------------------- API
    def reset(self, seed: int | None = None) -> torch.Tensor:
        """Start every world afresh; returns the observations ``[N, F]``."""
        if seed is None:
            seed = self._seed
            self._seed = None
        self.world.reset(seed=seed)
        self.variant.reset()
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
        self._require_reset()
        return self._flat(self.world.state.vid[:, : self.num_learned]).clone()

    def scripted_actions(self) -> torch.Tensor:
        """The scripted controller's decision as actions of this env for every row (the
        ``scripted`` baseline and the imitation expert): ``[N, 2]`` for ``continuous``, ``[N]``
        meta-action indices for ``meta`` (:meth:`mazone.core.actions.meta.MetaActions.expert`)."""
        self._require_reset()
        if self.action_type == "meta":
            return self._flat(self.variant.actions.expert())
        if self.action_type != "continuous":
            raise ValueError(
                f"scripted_actions() needs action_type 'continuous' or 'meta' (this env has {self.action_type!r})"
            )
        return self._flat(self.world.scripted_learned_actions())

    def baseline_observation(self, kind: str = "empty_road") -> torch.Tensor:
        """Attribution baseline ``[F]``; see :func:`baseline_observation`."""
        return baseline_observation(self.world, self.variant, kind)

    def _require_reset(self) -> None:
        if not self._ready:
            raise RuntimeError("call reset() before using the environment")

    def step(
        self, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, dict[str, Any]]:
        """Advance every world by ``dt``.

        Args:
            actions: ``[N, action_dim]`` float for continuous action types (``continuous``:
                ``[acceleration, steering]`` in ``[-1, 1]``; values outside the space are clipped,
                as highway-env's ``ContinuousAction`` does), or ``[N]`` / ``[N, 1]`` integer indices
                for discrete ones (see :mod:`mazone.core.actions`). A wrong shape, an index out of
                range or NaN/inf raises ``ValueError``. Never modified.

        Returns:
            ``(obs [N, F], reward [N], terminated [N], truncated [N], info)``; see
            ``docs/engine_api.md`` for ``info``. ``info["kpis"]``: dict name -> Tensor[N] of the
            behaviour KPIs (:mod:`mazone.core.kpi`) of the car that drove each row this step
            (complete for the finished rows); ``info["action_mask"]``: BoolTensor[N, n] of the
            actions allowed for the rows' current cars (``maneuver``), else ``None``.
        """
        self._require_reset()
        a = self.variant.actions.check_batch(actions, self.num_envs)
        a = a.view(self.num_worlds, self.num_learned, *a.shape[1:])
        res = self.variant.step(a)
        done = res.terminated | res.truncated
        any_done = bool(done.any())
        final = None
        if any_done and self.final_observation:
            final = self.variant.observe()[0]
        if any_done:
            self.world.spawn_learned(done)
        obs, critic = self._observe()
        if final is not None:
            final = self._flat(final)
        elif self.final_observation:
            final = _clone(obs)  # no car finished: the rows' last observations are the current ones
        info = {
            "reward_terms": {k: self._flat(v) for k, v in res.terms.items()},
            "event": self._flat(res.event),
            "final_observation": final,  # None when off (training): not computed, so not given
            "critic_obs": critic,
            "speed": self._flat(res.speed),
            "episode_length": self._flat(res.episode_length),
            "action_mask": self.action_mask(),
            "kpis": {k: self._flat(v) for k, v in self.variant.last_kpis.items()},
        }
        return obs, self._flat(res.reward), self._flat(res.terminated), self._flat(res.truncated), info

    def state_dict(self) -> dict[str, Any]:
        """The complete engine state (worlds, random generator, controller and variant state,
        current observations): tensors and plain values only (``weights_only``-safe). Restoring it
        with :meth:`load_state_dict` into an env of the same config continues bit-identically."""
        from mazone.core.snapshot import state_dict

        self._require_reset()
        return {CONFIG_KEY: self._state_config(), **state_dict(self)}

    def _state_config(self) -> str:
        """What a state depends on: the config (without the keys that do not change the state:
        ``compile``, ``render_mode``) and the number of worlds, as JSON."""
        cfg = {k: v for k, v in self.config.to_dict().items() if k not in ("compile", "render_mode")}
        return json.dumps({"num_worlds": self.num_worlds, **cfg}, sort_keys=True, default=str)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (``ValueError`` if it comes from another config)."""
        from mazone.core.snapshot import load_state_dict

        if not isinstance(state, dict):
            raise ValueError(f"load_state_dict needs the dict of state_dict(), got {type(state).__name__}")
        state = dict(state)
        saved = state.pop(CONFIG_KEY, None)  # absent in states saved before it was recorded
        if saved is not None and saved != self._state_config():
            mine, theirs = json.loads(self._state_config()), json.loads(saved)
            diff = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
            raise ValueError(
                "engine state comes from an environment with another config: "
                + ", ".join(f"{k} = {theirs.get(k)!r} there, {mine.get(k)!r} here" for k in diff)
            )
        if self._critic is not None:
            # The observations step() and reset() returned are views of this buffer: the load
            # writes into a fresh one, so that the caller's tensors keep their values.
            self._critic = self._critic.clone()
        load_state_dict(self, state)

    def event_names(self) -> tuple[str, ...]:
        return EVENT_NAMES
