"""Self-play against an opponent pool: frozen snapshots of the run's own recent checkpoints.

With ``opponents = "pool"`` a seeded fraction of the learned rows is driven by a snapshot drawn
from the pool; those rows act in the worlds but are hidden from rsl-rl by
:class:`~mazone.policies.rsl_adapter.MazoneVecEnv`, so they are never trained on.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TypedDict

import torch

from mazone.policies.config import TrainConfig
from mazone.policies.loader import Policy, load_policy

Opponent = Callable[[torch.Tensor, torch.Tensor | None], torch.Tensor]
"""An opponent driver: observations ``[N, F]`` and the action mask (or ``None``) -> actions."""


class PoolState(TypedDict):
    """:meth:`OpponentPool.state_dict` (plain data: it goes into checkpoints)."""

    fixed: list[str]
    recent: list[str]
    current: str | None
    generator: torch.Tensor


class OpponentPool:
    """Frozen snapshots for the opponent rows, sampled (seeded) from recent run checkpoints.

    Run checkpoints are referenced by file name inside the run folder; ``fixed`` entries (the
    ``opponent_checkpoints`` config) are paths and always stay in the pool.
    """

    def __init__(self, cfg: TrainConfig, run_dir: Path) -> None:
        self.scenario = cfg.scenario
        self.pool_size = cfg.pool_size
        self.run_dir = run_dir
        self.fixed = [str(p) for p in cfg.opponent_checkpoints]
        self.recent: list[str] = []
        self.current: str | None = None
        self.generator = torch.Generator().manual_seed(cfg.seed + 7919)
        self._cache: dict[str, Policy] = {}
        for entry in self.fixed:  # a bad file fails now, not after the DAgger phase
            self.policy(entry)

    def add(self, file_name: str) -> None:
        """Make a new run checkpoint available (the oldest beyond ``pool_size`` drop out)."""
        self.recent = (self.recent + [file_name])[-self.pool_size :]

    def draw(self) -> Policy:
        """Draw a snapshot uniformly from the pool and return it (loaded once, then cached)."""
        candidates = self.fixed + self.recent
        if not candidates:
            raise RuntimeError("the opponent pool is empty")
        index = int(torch.randint(len(candidates), (1,), generator=self.generator))
        self.current = candidates[index]
        return self.policy(self.current)

    def policy(self, entry: str) -> Policy:
        """The snapshot ``entry`` (a run checkpoint's file name or a fixed path), loaded once."""
        if entry not in self._cache:
            path = Path(entry) if entry in self.fixed else self.run_dir / entry
            self._cache = {k: v for k, v in self._cache.items() if k in self.fixed + self.recent}
            # Building the network draws initial weights from torch's global generator, which the
            # run's own sampling uses: a resumed run loads its snapshots at other times than an
            # unbroken one, so the load must not move that generator.
            with torch.random.fork_rng(devices=[]):
                self._cache[entry] = load_policy(str(path), self.scenario)
        return self._cache[entry]

    def state_dict(self) -> PoolState:
        return {
            "fixed": list(self.fixed),
            "recent": list(self.recent),
            "current": self.current,
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, state: PoolState) -> None:
        self.fixed = list(state["fixed"])
        self.recent = list(state["recent"])
        self.current = state["current"]
        self.generator.set_state(state["generator"])


def as_opponent(policy: Policy) -> Opponent:
    """A frozen snapshot as the adapter's opponent: it samples its own action distribution."""

    def act(obs: torch.Tensor, action_mask: torch.Tensor | None) -> torch.Tensor:
        return policy.act(obs, deterministic=False, action_mask=action_mask)

    return act
