"""How each family of highway-env ids scores and ends one controlled car (reward, reward terms,
termination, arrival), read out of the id's own methods."""

from __future__ import annotations

import contextlib
import inspect
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from highway_env.envs.common.abstract import AbstractEnv
from highway_env.envs.intersection_env import IntersectionEnv
from highway_env.envs.parking_env import ParkingEnv
from highway_env.vehicle.kinematics import Vehicle


@contextlib.contextmanager
def _as_ego(highway: AbstractEnv, vehicle: Vehicle) -> Iterator[None]:
    """Temporarily make ``vehicle`` highway-env's ``env.vehicle`` (``controlled_vehicles[0]``)."""
    original = highway.controlled_vehicles
    highway.controlled_vehicles = [vehicle] + [v for v in original if v is not vehicle]
    try:
        yield
    finally:
        highway.controlled_vehicles = original


def _float_terms(terms: dict[str, Any]) -> dict[str, float]:
    return {name: float(value) for name, value in terms.items()}


@dataclass(frozen=True)
class AgentRules:
    """How a family of highway-env ids scores and ends one controlled car.

    Attributes:
        max_controlled: most controlled cars the layout can place without stacking them
            (None: no limit beyond what the id itself places).
        reward: (env, action, vehicle, agent_obs) -> that car's scalar reward.
        terms: (env, action, vehicle, agent_obs) -> that car's named reward components.
        terminated: (env, vehicle, agent_obs) -> whether that car's episode is over.
        arrived: (env, vehicle, agent_obs) -> whether that car reached its goal.

    """

    max_controlled: int | None
    reward: Callable[[AbstractEnv, Any, Vehicle, Any], float]
    terms: Callable[[AbstractEnv, Any, Vehicle, Any], dict[str, float]]
    terminated: Callable[[AbstractEnv, Vehicle, Any], bool]
    arrived: Callable[[AbstractEnv, Vehicle, Any], bool]


def _ego_reward(highway: AbstractEnv, action: Any, vehicle: Vehicle, obs: Any) -> float:
    with _as_ego(highway, vehicle):
        return float(highway._reward(action))


def _ego_terms(highway: AbstractEnv, action: Any, vehicle: Vehicle, obs: Any) -> dict[str, float]:
    with _as_ego(highway, vehicle):
        try:
            return _float_terms(highway._rewards(action))
        except NotImplementedError:
            return {}


def _ego_terminated(highway: AbstractEnv, vehicle: Vehicle, obs: Any) -> bool:
    with _as_ego(highway, vehicle):
        return bool(highway._is_terminated())


def _ego_arrived(highway: AbstractEnv, vehicle: Vehicle, obs: Any) -> bool:
    success = getattr(highway, "_is_success", None)
    if success is None or inspect.signature(success).parameters:
        return False
    with _as_ego(highway, vehicle):
        return bool(success())


_EGO_RULES = AgentRules(
    max_controlled=None,
    reward=_ego_reward,
    terms=_ego_terms,
    terminated=_ego_terminated,
    arrived=_ego_arrived,
)

_INTERSECTION_RULES = AgentRules(
    # One incoming lane per arm: the fifth controlled car is placed on arm 0 again, ~5 m from the
    # first one (IntersectionEnv._make_vehicles uses ego_id % 4).
    max_controlled=4,
    reward=lambda h, a, v, o: float(h._agent_reward(a, v)),
    terms=lambda h, a, v, o: _float_terms(h._agent_rewards(a, v)),
    terminated=lambda h, v, o: bool(h._agent_is_terminal(v)),
    arrived=lambda h, v, o: bool(h.has_arrived(v)),
)


def _parking_reward(highway: AbstractEnv, action: Any, vehicle: Vehicle, obs: Any) -> float:
    terms = _parking_terms(highway, action, vehicle, obs)
    return terms["goal_reward"] + highway.config["collision_reward"] * terms["collision_reward"]


def _parking_terms(highway: AbstractEnv, action: Any, vehicle: Vehicle, obs: Any) -> dict[str, float]:
    goal = highway.compute_reward(obs["achieved_goal"], obs["desired_goal"], {})
    return {"goal_reward": float(goal), "collision_reward": float(vehicle.crashed)}


def _parking_arrived(highway: AbstractEnv, vehicle: Vehicle, obs: Any) -> bool:
    return bool(highway._is_success(obs["achieved_goal"], obs["desired_goal"]))


_PARKING_RULES = AgentRules(
    # ParkingEnv._create_vehicles puts controlled car i at x = (i - n // 2) * 10 m between the two
    # rows of 14 spots; from the eighth car on, two cars share the outermost spot and highway-env
    # fails with "list.remove(x): x not in list".
    max_controlled=7,
    reward=_parking_reward,
    terms=_parking_terms,
    terminated=lambda h, v, o: bool(v.crashed) or _parking_arrived(h, v, o),
    arrived=_parking_arrived,
)


def rules_for(cls: type) -> AgentRules:
    """The rules of the highway-env env class ``cls``."""
    if issubclass(cls, IntersectionEnv):
        return _INTERSECTION_RULES
    if issubclass(cls, ParkingEnv):
        return _PARKING_RULES
    return _EGO_RULES
