"""PettingZoo front-end for *unmodified* highway-env environments with several controlled cars.

``highway_env_v0`` runs one of highway-env's own environments (``intersection-v1``,
``highway-v0``, ...) with ``controlled_vehicles = num_learned``, highway-env's
``MultiAgentAction`` / ``MultiAgentObservation`` wrapped around the id's own action and
observation types, and turns it into a PettingZoo ``ParallelEnv``. It is the reference side of
``mazone bench`` and a way to train mazone's policies against highway-env itself.

Usage::

    from mazone.envs import highway_env_v0

    env = highway_env_v0.parallel_env("intersection-v1", num_learned=4, duration=8)
    obs, infos = env.reset(seed=0)
    while env.agents:
        actions = {a: env.action_space(a).sample() for a in env.agents}
        obs, rewards, terminations, truncations, infos = env.step(actions)

Agents
    ``learned_<i>`` drives highway-env's ``controlled_vehicles[i]``. highway-env never adds a
    controlled car after reset, so ``possible_agents`` is fixed and names are never revived.
    An agent leaves ``agents`` on the step it terminates (crashed, arrived, or off road where the
    id treats that as terminal) or when the episode reaches ``duration``: then every live agent
    is truncated, including one that also terminates on that step (its ``event`` says why).
    Its car stays in highway-env's simulation (highway-env itself has no way to remove a
    controlled car): a crashed car brakes to a stop as highway-env's dynamics make it, a car that
    arrived keeps driving with the neutral action (zero acceleration and steering, or ``IDLE``).

Rewards and terminations (computed here, per agent)
    highway-env's single-agent ids (``highway-v0``, ``exit-v0``, ``racetrack-v0``) compute the
    reward and termination of ``controlled_vehicles[0]`` only. mazone evaluates the id's own
    ``_reward`` / ``_rewards`` / ``_is_terminated`` once per agent with that agent's car placed
    first, so every agent gets exactly the number highway-env would give it as the ego car.
    Intersection ids use highway-env's per-vehicle ``_agent_reward`` / ``_agent_rewards`` /
    ``_agent_is_terminal`` (the numbers in its ``info["agents_rewards"]``); parking ids use the
    per-car goal distance and crash penalty of ``ParkingEnv._reward``.

Spaces
    One observation space object and one action space object, shared by all agents: one element
    of highway-env's ``Tuple`` spaces (for example ``Box(-inf, inf, (5, 8), float32)`` and
    ``Box(-1, 1, (2,), float32)`` for ``intersection-v1``).

Infos (per agent)
    ``reward_terms`` (dict name -> float: the id's named reward components for that car),
    ``event`` (None | "collision" | "off_road" | "arrived" | "timeout"), ``speed`` [m/s],
    ``crashed`` (bool), ``vehicle_index`` (index into ``controlled_vehicles``).

Constructor arguments
    ``env_id`` (a highway-env Gymnasium id), ``num_learned`` (>= 1; at most 4 on intersection
    ids, whose layout has one approach lane per arm, and 7 on parking ids; ids that always place
    one ego car are rejected), ``render_mode`` (None, "rgb_array",
    "human"), and any highway-env config key as a keyword argument (``duration`` [s],
    ``policy_frequency`` [Hz], ``simulation_frequency`` [Hz], ``action`` / ``observation``:
    the per-agent type dicts, wrapped in the multi-agent types here).

Process-wide state
    ``IntersectionEnv._make_vehicles`` assigns ``DISTANCE_WANTED``, ``COMFORT_ACC_MAX`` and
    ``COMFORT_ACC_MIN`` on the ``IDMVehicle`` class, which changes every other highway-env (or
    mazone reference) in the process. This wrapper snapshots the public class attributes of every
    highway-env vehicle class around each call into highway-env: inside a call the env sees the
    values it saw when it last ran (so its own dynamics are exactly highway-env's), outside the
    classes are left as the rest of the process set them.

Version history
    v0: initial release (highway-env 1.12); ``raw_env`` is the unwrapped AEC env (it was the
    parallel env), ``env`` it with PettingZoo's order-enforcing wrapper.
"""

from __future__ import annotations

import copy
import inspect
import os
from typing import Any

import gymnasium
import highway_env
import numpy as np
from gymnasium import spaces
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.envs.common.action import (
    ActionType,
    ContinuousAction,
    DiscreteAction,
    DiscreteMetaAction,
)
from highway_env.vehicle.kinematics import Vehicle
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from mazone.envs.highway_env_rules import rules_for
from mazone.envs.highway_env_shield import ClassAttributeShield

__all__ = ["HighwayEnvParallel", "env", "parallel_env", "raw_env"]

_MULTI_ACTION = "MultiAgentAction"
_MULTI_OBSERVATION = "MultiAgentObservation"


def _whole(v: float) -> bool:
    """Whether ``v`` is a finite whole number (a float that can stand for an index)."""
    return bool(np.isfinite(v)) and float(v).is_integer()


def _neutral_action(action_type: ActionType) -> Any:
    """The action that keeps a finished car's speed and heading (or lane and target speed)."""
    if isinstance(action_type, DiscreteAction):
        grid = np.stack(
            np.meshgrid(
                *[np.linspace(-1.0, 1.0, action_type.actions_per_axis)] * action_type.size,
                indexing="ij",
            ),
            axis=-1,
        ).reshape(-1, action_type.size)
        return int(np.argmin(np.linalg.norm(grid, axis=1)))
    if isinstance(action_type, ContinuousAction):
        return np.zeros(action_type.space().shape, dtype=np.float32)
    if isinstance(action_type, DiscreteMetaAction):
        return int(action_type.actions_indexes["IDLE"])
    raise ValueError(f"unsupported highway-env action type {type(action_type).__name__}")


def _single_agent_config(config: dict[str, Any], key: str, multi_type: str, inner: str) -> dict:
    """The per-agent type dict of ``config[key]`` (unwrapping an id's own multi-agent type)."""
    value = config[key]
    if not isinstance(value, dict) or "type" not in value:
        raise ValueError(f"{key} must be a highway-env type dict with a 'type' key, got {value!r}")
    return dict(value[inner]) if value["type"] == multi_type else dict(value)


def _env_class(env_id: str) -> type:
    highway_env._register_highway_envs()
    if env_id not in gymnasium.registry:
        raise ValueError(f"env_id {env_id!r} is not a registered Gymnasium id")
    spec = gymnasium.spec(env_id)
    entry = spec.entry_point
    cls = gymnasium.envs.registration.load_env_creator(entry) if isinstance(entry, str) else entry
    if not (isinstance(cls, type) and issubclass(cls, AbstractEnv)):
        raise ValueError(f"env_id {env_id!r} is not a highway-env environment (entry {entry!r})")
    parameters = inspect.signature(cls.__init__).parameters
    if not {"config", "render_mode"} <= parameters.keys():
        raise ValueError(
            f"env_id {env_id!r} is not supported: its constructor {cls.__name__}.__init__ does not "
            "take highway-env's config and render_mode arguments"
        )
    return cls


class HighwayEnvParallel(ParallelEnv):
    """PettingZoo ParallelEnv around one highway-env instance (see the module docstring)."""

    metadata = {
        "name": "highway_env_v0",
        "render_modes": ["rgb_array", "human"],
        "is_parallelizable": True,
    }

    def __init__(
        self,
        env_id: str = "intersection-v1",
        num_learned: int = 4,
        render_mode: str | None = None,
        **highway_config: Any,
    ) -> None:
        if not isinstance(num_learned, (int, np.integer)) or isinstance(num_learned, bool):
            raise ValueError(f"num_learned must be an int >= 1, got {num_learned!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be one of None, 'rgb_array', 'human', got {render_mode!r}")
        cls = _env_class(env_id)
        self._rules = rules_for(cls)
        limit = self._rules.max_controlled
        if num_learned < 1 or (limit is not None and num_learned > limit):
            upper = "" if limit is None else f" and <= {limit}"
            raise ValueError(
                f"num_learned must be >= 1{upper} for {env_id!r}, got {num_learned}"
                + ("" if limit is None else f": its layout places at most {limit} controlled cars")
            )
        if render_mode == "rgb_array":
            # SDL's "dummy" driver makes highway-env skip drawing (black frames); "offscreen"
            # draws into memory without a display.
            os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

        config = cls.default_config()
        unknown = sorted(set(highway_config) - set(config) - {"controlled_vehicles"})
        if unknown:
            raise ValueError(
                f"unknown highway-env config key(s) {unknown} for {env_id!r}; valid keys: {sorted(config)}"
            )
        if "controlled_vehicles" in highway_config:
            raise ValueError("pass num_learned instead of controlled_vehicles")
        config.update(copy.deepcopy(highway_config))
        config["controlled_vehicles"] = int(num_learned)
        config["action"] = {
            "type": _MULTI_ACTION,
            "action_config": _single_agent_config(config, "action", _MULTI_ACTION, "action_config"),
        }
        config["observation"] = {
            "type": _MULTI_OBSERVATION,
            "observation_config": _single_agent_config(config, "observation", _MULTI_OBSERVATION, "observation_config"),
        }

        self.env_id = env_id
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": config["policy_frequency"]}
        self._shield = ClassAttributeShield()
        with self._shield.active():
            # AbstractEnv.__init__ already resets once, placing the controlled cars.
            self.highway: AbstractEnv = cls(config=config, render_mode=render_mode)
        placed = len(self.highway.controlled_vehicles)
        if placed != num_learned:
            self.highway.close()
            raise ValueError(
                f"num_learned={num_learned} but {env_id!r} places {placed} controlled car(s): "
                "its layout creates a fixed number of ego cars"
            )

        self.possible_agents = [f"learned_{i}" for i in range(int(num_learned))]
        self.agents: list[str] = []
        self._was_reset = False
        self._observation_space = self.highway.observation_space[0]
        self._action_space = self.highway.action_space[0]
        self._neutral = _neutral_action(self.highway.action_type.agents_action_types[0])

    # -- spaces ---------------------------------------------------------------------------------

    def observation_space(self, agent: str) -> spaces.Space:
        self._check_agent(agent)
        return self._observation_space

    def action_space(self, agent: str) -> spaces.Space:
        self._check_agent(agent)
        return self._action_space

    def _check_agent(self, agent: str) -> None:
        if agent not in self.possible_agents:
            raise ValueError(f"unknown agent {agent!r}; agents are {self.possible_agents}")

    # -- properties -----------------------------------------------------------------------------

    @property
    def dt(self) -> float:
        """Policy period [s]: simulated time between two ``step`` calls."""
        return 1.0 / float(self.highway.config["policy_frequency"])

    @property
    def agent_vehicles(self) -> dict[str, Vehicle]:
        """Agent name -> its highway-env vehicle (finished agents included)."""
        return dict(zip(self.possible_agents, self.highway.controlled_vehicles, strict=True))

    # -- PettingZoo API -------------------------------------------------------------------------

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict[str, Any], dict[str, dict]]:
        """Reset highway-env (its ``np_random`` drives every random draw) and the agent list.

        ``seed`` also seeds the shared action and observation spaces; ``options`` is passed to
        highway-env (``{"config": {...}}`` reconfigures it).
        """
        with self._shield.active():
            obs, _ = self.highway.reset(seed=seed, options=options)
        if seed is not None:
            self._action_space.seed(seed)
            self._observation_space.seed(seed)
        self.agents = list(self.possible_agents)
        self._was_reset = True
        vehicles = self.highway.controlled_vehicles
        infos = {agent: self._info(vehicles[i], i, terms={}, event=None) for i, agent in enumerate(self.agents)}
        return {agent: obs[i] for i, agent in enumerate(self.agents)}, infos

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[dict[str, Any], dict[str, float], dict[str, bool], dict[str, bool], dict[str, dict]]:
        """Step all controlled cars once (``1 / policy_frequency`` seconds).

        ``actions`` must hold an action for every live agent; actions of agents that already
        finished are ignored (their cars get the neutral action).
        """
        if not self._was_reset:
            raise RuntimeError("call reset() before step()")
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict of agent name -> action, got {type(actions).__name__}")
        unknown = set(actions) - set(self.possible_agents)
        if unknown:
            raise ValueError(f"actions for unknown agents {sorted(unknown)}")
        missing = [agent for agent in self.agents if agent not in actions]
        if missing:
            raise ValueError(f"actions missing for live agents {missing}")
        live = list(self.agents)
        checked = {agent: self._check_action(agent, actions[agent]) for agent in live}
        joint = tuple(checked[agent] if agent in live else self._neutral for agent in self.possible_agents)
        with self._shield.active():
            obs, _, _, _, _ = self.highway.step(joint)
            truncated = bool(self.highway._is_truncated())
            vehicles = self.highway.controlled_vehicles
            observations, rewards, terminations, truncations, infos = {}, {}, {}, {}, {}
            for agent in live:
                i = self.possible_agents.index(agent)
                vehicle, agent_obs = vehicles[i], obs[i]
                done = self._rules.terminated(self.highway, vehicle, agent_obs)
                observations[agent] = agent_obs
                rewards[agent] = self._rules.reward(self.highway, joint, vehicle, agent_obs)
                terminations[agent] = done
                # Every live agent is truncated at the time limit, also one that terminates on
                # that step, so "all agents truncated" marks the episode end for RLlib's wrapper.
                truncations[agent] = truncated
                infos[agent] = self._info(
                    vehicle,
                    i,
                    terms=self._rules.terms(self.highway, joint, vehicle, agent_obs),
                    event=self._event(vehicle, agent_obs, done, truncated),
                )
        self.agents = [a for a in live if not (terminations[a] or truncations[a])]
        return observations, rewards, terminations, truncations, infos

    def _check_action(self, agent: str, action: Any) -> Any:
        """A live agent's action as highway-env takes it; ``ValueError`` naming the agent for a
        wrong shape or type, NaN / inf, or a discrete index out of range or not whole (values
        outside a Box are clipped by highway-env, as in mazone's envs)."""
        from mazone.core.actions.base import action_array

        space = self._action_space
        a = action_array(action, agent)
        if isinstance(space, spaces.Discrete):
            v = a.reshape(()).item() if a.size == 1 and a.ndim <= 1 else None
            number = isinstance(v, (int, float)) and not isinstance(v, bool) and a.dtype.kind in "iuf"
            if not isinstance(v, (int, float)) or not number or (isinstance(v, float) and not _whole(v)):
                raise ValueError(f"action of {agent} must be one integer in [0, {space.n - 1}], got {action!r}")
            index = int(v)
            if not 0 <= index < int(space.n):
                raise ValueError(f"action of {agent} = {index} is out of range [0, {space.n - 1}]")
            return index
        if a.dtype.kind not in "iuf":
            raise ValueError(f"action of {agent} must be real numbers, got {action!r} (dtype {a.dtype})")
        if a.shape != space.shape:
            raise ValueError(f"action of {agent} must have shape {space.shape}, got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"action of {agent} contains NaN or inf: {a.tolist()}")
        return a.astype(space.dtype)

    def _event(self, vehicle: Vehicle, obs: Any, terminated: bool, truncated: bool) -> str | None:
        if not terminated:
            return "timeout" if truncated else None
        if vehicle.crashed:
            return "collision"
        if self._rules.arrived(self.highway, vehicle, obs) or vehicle.on_road:
            return "arrived"
        return "off_road"

    @staticmethod
    def _info(vehicle: Vehicle, index: int, terms: dict[str, float], event: str | None) -> dict:
        return {
            "reward_terms": terms,
            "event": event,
            "speed": float(vehicle.speed),
            "crashed": bool(vehicle.crashed),
            "vehicle_index": index,
        }

    def render(self) -> np.ndarray | None:
        """An RGB frame ``[H, W, 3]`` uint8 for ``render_mode="rgb_array"`` (None otherwise)."""
        if self.render_mode is None:
            return None
        with self._shield.active():
            return self.highway.render()

    def close(self) -> None:
        self.highway.close()


def parallel_env(
    env_id: str = "intersection-v1",
    num_learned: int = 4,
    render_mode: str | None = None,
    **highway_config: object,
) -> HighwayEnvParallel:
    """PettingZoo ParallelEnv over highway-env's ``env_id`` with ``num_learned`` controlled cars."""
    return HighwayEnvParallel(env_id, num_learned, render_mode, **highway_config)


def raw_env(
    env_id: str = "intersection-v1",
    num_learned: int = 4,
    render_mode: str | None = None,
    **highway_config: object,
) -> AECEnv:
    """The AEC form of :func:`parallel_env`, unwrapped (PettingZoo's ``parallel_to_aec_wrapper``)."""
    return parallel_to_aec_wrapper(parallel_env(env_id, num_learned, render_mode, **highway_config))


def env(
    env_id: str = "intersection-v1",
    num_learned: int = 4,
    render_mode: str | None = None,
    **highway_config: object,
) -> OrderEnforcingWrapper:
    """The AEC form of :func:`parallel_env` with PettingZoo's order-enforcing wrapper (the
    parallel env checks each action when the last agent of a step has acted)."""
    return OrderEnforcingWrapper(raw_env(env_id, num_learned, render_mode, **highway_config))
