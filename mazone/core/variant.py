"""One world's configured variant: its action type, observation set, reward terms and KPIs.

The front-ends (:class:`mazone.vector.VectorEnv`, :class:`mazone.envs.driving.DrivingParallelEnv`)
step the world through :meth:`Variant.step` and observe it through :meth:`Variant.observe`, so
that every ``action_type`` / ``observation`` / ``reward`` combination works in both.
"""

from __future__ import annotations

from dataclasses import replace
from typing import ClassVar, Protocol

import torch

from mazone.core.actions import ACTION_NAMES, make_adapter
from mazone.core.control.idm import IDMParams
from mazone.core.kpi import KpiTracker
from mazone.core.observation.default import Observation
from mazone.core.observation.sets import make_observation_set
from mazone.core.outcome import StepResult
from mazone.core.protocols import WorldView
from mazone.core.rewards import paper_terms
from mazone.core.rewards.presets import BASE_TERMS, EXTRA_TERMS, combine


class SteppedWorld(WorldView, Protocol):
    """The world a :class:`Variant` drives: a :class:`mazone.core.protocols.WorldView` it also
    steps and configures (:class:`mazone.core.world.World`)."""

    weights: dict[str, float]
    """The engine's reward weights (``cfg.reward`` resolved)."""

    def set_params(self, params: IDMParams) -> None:
        """New scripted-controller parameters, the next commands computed with them."""
        ...

    def step(self, accel: torch.Tensor, steer: torch.Tensor, kpi: KpiTracker | None = None) -> StepResult:
        """Advance every world by ``dt`` with the learned slots' commands (``[W, L]``, [m/s^2] and [rad])."""
        ...


class Variant:
    """Adapters of ``world.cfg``'s variant keys around one :class:`mazone.core.world.World`.

    Attributes:
        actions: the :class:`mazone.core.actions.base.ActionAdapter` of ``action_type``.
        obs_set: the observation set of ``observation`` (:mod:`mazone.core.observation`).
        term_names: the reward terms reported (the engine's plus every weighted seed-paper term).
        kpis: the :class:`mazone.core.kpi.KpiTracker`.
    """

    state_fields: ClassVar[tuple[str, ...]] = ("actions", "kpis", "obs_set", "last_kpis")
    """The variant's state (:mod:`mazone.core.snapshot`)."""

    def __init__(self, world: SteppedWorld) -> None:
        self.world = world
        cfg = world.cfg
        if cfg.traffic_params:
            world.set_params(replace(world.params, **{k: float(v) for k, v in cfg.traffic_params.items()}))
        self.actions = make_adapter(cfg.action_type, world)
        self.action_names = ACTION_NAMES[cfg.action_type]
        self.weights = dict(world.weights)
        self.extra = tuple(t for t in EXTRA_TERMS if self.weights.get(t, 0.0) != 0.0)
        self.term_names = BASE_TERMS + self.extra
        self._need_rss = "overtaking" in self.extra
        self.kpis = KpiTracker(world)
        """Stepped inside the world's step (the compiled core: no graph call of its own)."""
        self.obs_set = make_observation_set(cfg, world, self.actions)
        self.last_kpis: dict[str, torch.Tensor] = {}

    @property
    def masked(self) -> bool:
        """The action type comes with an action mask."""
        return self.actions.name == "maneuver"

    def reset(self) -> None:
        """Forget every car (after ``world.reset``)."""
        self.actions.reset()
        self.kpis.reset()
        self.obs_set.reset()

    def step(self, actions: torch.Tensor) -> StepResult:
        """Step the world with ``actions`` (``[W, L, dim]`` float or ``[W, L]`` long, validated).

        Returns the world's :class:`mazone.core.outcome.StepResult` with the seed-paper terms added
        and the reward recombined; :attr:`last_kpis` holds the KPIs of the cars of this step.
        """
        w = self.world
        accel, steer = self.actions.command(actions)
        before = paper_terms.snapshot(w, self._need_rss) if self.extra else None
        res = w.step(accel, steer, kpi=self.kpis)
        if before is not None:
            res.terms.update(paper_terms.extra_terms(w, before, self.extra, self.actions.changed))
            res.reward = combine(res.terms, self.weights)
        self.last_kpis = res.kpis
        self.obs_set.after_step()
        return res

    def observe(self) -> tuple[Observation, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(obs, raw, critic_extra, neighbor_ids)`` of the learned slots (see the observation set)."""
        return self.obs_set.observe()

    def action_mask(self) -> torch.Tensor | None:
        """``[W, L, n]`` allowed actions, or ``None``."""
        return self.actions.action_mask()


__all__ = ["SteppedWorld", "Variant"]
