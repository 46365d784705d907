"""The AEC (turn-by-turn) form of :class:`~mazone.envs.driving.DrivingParallelEnv`.

PettingZoo's ``parallel_to_aec_wrapper`` buffers the agents' actions until every live agent has
acted, then steps the parallel env once. :class:`DrivingAECEnv` is that wrapper plus what the
parallel env offers beyond PettingZoo's API (the observation metadata, the global state) and a
check of each action on its own ``step``.
"""

from __future__ import annotations

import numpy as np
from pettingzoo.utils.conversions import parallel_to_aec_wrapper

from mazone.core.world import World
from mazone.envs.driving import DrivingParallelEnv


class DrivingAECEnv(parallel_to_aec_wrapper):
    """``raw_env()`` of the versioned env modules: the AEC env over one :class:`DrivingParallelEnv`.

    Args:
        parallel: the parallel env it steps (``self.env``; ``aec_to_parallel`` returns it).
    """

    env: DrivingParallelEnv

    def __init__(self, parallel: DrivingParallelEnv) -> None:
        super().__init__(parallel)

    @property
    def feature_names(self) -> tuple[str, ...]:
        """One name per entry of a vector observation (as the parallel env's)."""
        return self.env.feature_names

    @property
    def observation_layout(self) -> dict[str, slice]:
        """Observation part (``"ego"``, ``"neighbor_0"``, ...) -> its slice of the vector."""
        return self.env.observation_layout

    @property
    def feature_low(self) -> np.ndarray:
        """Raw value mapped to -1, per feature."""
        return self.env.feature_low

    @property
    def feature_high(self) -> np.ndarray:
        """Raw value mapped to +1, per feature."""
        return self.env.feature_high

    @property
    def action_names(self) -> tuple[str, ...]:
        """Names of the action components (continuous) or of the action indices (discrete)."""
        return self.env.action_names

    @property
    def state_feature_names(self) -> tuple[str, ...]:
        """One name per entry of :meth:`state`."""
        return self.env.state_feature_names

    @property
    def world(self) -> World:
        """The engine's world (one world: batch index 0)."""
        return self.env.world

    def step(self, action: object) -> None:
        """Buffer ``action`` (a number, list, numpy array or tensor; anything else is refused by
        name) of the selected agent, after checking it: a bad action raises on its
        own step, naming its agent, and is never buffered (else it would raise at a later agent's
        step and on every step after)."""
        agent = self.agent_selection
        terminated, truncated = bool(self.terminations.get(agent)), bool(self.truncations.get(agent))
        if (terminated or truncated) and action is not None:
            raise ValueError(
                f"{agent} is {'terminated' if terminated else 'truncated'}: "
                "its step takes the action None (which removes it), got an action"
            )
        if not (terminated or truncated):
            if action is None:
                raise ValueError(f"action of {agent} is None; None is only for a terminated or truncated agent")
            self.env.variant.actions.check_single(action, agent)
        super().step(action)
