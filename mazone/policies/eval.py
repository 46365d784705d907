"""Evaluate a policy through the PettingZoo env with fixed seeds (``mazone eval``).

An *episode* here is one learned car's trip: from the moment it enters until its event
(``arrived``, ``collision``, ``off_road`` or ``timeout``). Env episode ``j`` is reset with seed
``seed + j``; env episodes are run in order until ``episodes`` trips of the evaluated policy have
finished (the first ``episodes`` in finishing order are kept, so the result is a deterministic
function of the arguments).

Opponents: with an opponent pool, in every env episode ``round(opponent_fraction * num_learned)``
of the cars present at reset (and each later arrival with that probability) are driven by a
snapshot drawn from the pool (seeded); they are not counted in the figures.

:func:`evaluate_vector` computes the same figures from one batch of :func:`mazone.vector_env`
worlds (``mazone eval --backend vector``): much faster, a different (equally fixed) sample.

Figures (:func:`evaluate`): ``success_rate``, ``collision_rate``, ``off_road_rate``,
``timeout_rate`` (fractions of trips), ``mean_time_to_goal_s`` (mean duration of the arrived trips,
NaN if none), ``mean_speed_mps`` (mean speed over all evaluated car-steps), ``mean_return``, and
``per_episode``: one record per trip (``env_episode``, ``seed``, ``agent``, ``event``, ``steps``,
``time_s``, ``mean_speed_mps``, ``return``, ``reward_terms`` summed over the trip, and the engine's
``kpis`` when it reports them).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from mazone.core.args import check_seed
from mazone.core.outcome import EVENT_NAMES
from mazone.envs import scenario_module
from mazone.envs.driving import DrivingParallelEnv
from mazone.policies.config import ENGINE_ARGS
from mazone.policies.loader import Policy, load_policy


def make_parallel_env(scenario: str, num_learned: int, env_config: dict[str, object]) -> DrivingParallelEnv:
    """The PettingZoo ``ParallelEnv`` of the registered ``scenario`` (``mazone.envs.<scenario>_v0``)."""
    return scenario_module(scenario).parallel_env(num_learned=num_learned, **env_config)


def scenario_config(config: dict[str, Any]) -> dict[str, Any]:
    """A copy of ``config``; ``ValueError`` naming a key that is an env constructor argument
    evaluation sets itself (passed on, it would collide with that argument)."""
    for key in config:
        if key in ENGINE_ARGS:
            raise ValueError(f"env config key {key!r} is not a scenario config key ({ENGINE_ARGS[key]})")
    return dict(config)


def policy_env_config(policy: Policy, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Env config a policy was trained with (its ``train_config["env"]``) plus ``overrides``."""
    trained = dict(policy.checkpoint.get("train_config", {}).get("env", {}))
    return {**trained, **(overrides or {})}


def evaluate(
    policy: Policy,
    scenario: str,
    episodes: int = 500,
    seed: int = 0,
    num_learned: int = 4,
    env_config: dict[str, Any] | None = None,
    opponents: Sequence[Policy] = (),
    opponent_fraction: float = 0.25,
    deterministic: bool = True,
    max_env_episodes: int | None = None,
) -> dict[str, Any]:
    """Run ``policy`` until ``episodes`` trips finished; return the figures (module docstring).

    Args:
        policy: From :func:`mazone.policies.loader.load_policy`.
        scenario: Scenario name (``mazone.envs.<scenario>_v0``).
        episodes: Car trips to evaluate (>= 1).
        seed: Seed of env episode 0 (env episode ``j`` uses ``seed + j``) and of the opponent draws.
        num_learned: Learned cars per world.
        env_config: Scenario config; defaults to the policy's training env config.
        opponents: Frozen policies sharing the road (empty: every learned car runs ``policy``).
        opponent_fraction: Fraction of the learned cars driven by opponents, in ``(0, 1)``.
        deterministic: Mean / most likely actions (``False``: sample).
        max_env_episodes: Safety cap on env episodes (default ``10 * episodes``).

    """
    seed = _check_eval_args(episodes, seed, num_learned, opponents, opponent_fraction)
    config = scenario_config(policy_env_config(policy) if env_config is None else env_config)
    env = make_parallel_env(scenario, num_learned, config)
    raw_env = env.unwrapped
    for p in (policy, *opponents):
        p.check_env(raw_env.config.action_type, raw_env.variant.obs_set.spec.size)
    dt = float(raw_env.config.dt)
    rng = np.random.default_rng(seed)
    records: list[dict[str, Any]] = []
    cap = max_env_episodes if max_env_episodes is not None else 10 * episodes
    env_episode = 0
    while len(records) < episodes:
        if env_episode >= cap:
            raise RuntimeError(f"only {len(records)} trips finished in {cap} env episodes")
        episode_seed = seed + env_episode
        obs, infos = env.reset(seed=episode_seed)
        role: dict[str, Policy] = {}
        if opponents:
            k = round(opponent_fraction * len(env.agents))
            chosen = set(rng.choice(len(env.agents), size=k, replace=False).tolist()) if k else set()
            for i, agent in enumerate(env.agents):
                role[agent] = opponents[rng.integers(len(opponents))] if i in chosen else policy
        trips: dict[str, dict[str, Any]] = {}
        while env.agents:
            for agent in env.agents:
                if agent not in role:
                    use_opp = bool(opponents) and rng.random() < opponent_fraction
                    role[agent] = opponents[rng.integers(len(opponents))] if use_opp else policy
                trips.setdefault(agent, _new_trip(env_episode, episode_seed, agent))
            actions = _actions(env, obs, role, deterministic)
            obs, rewards, terminations, truncations, infos = env.step(actions)
            for agent, trip in list(trips.items()):
                if agent not in rewards or trip.get("event"):
                    continue
                info = infos.get(agent, {})
                trip["steps"] += 1
                trip["return"] += float(rewards[agent])
                speed = float(info.get("speed", math.nan))
                trip["speed_sum"] += speed
                for name, value in (info.get("reward_terms") or {}).items():
                    trip["reward_terms"][name] = trip["reward_terms"].get(name, 0.0) + float(value)
                if terminations.get(agent) or truncations.get(agent):
                    trip["event"] = info.get("event") or ("timeout" if truncations.get(agent) else "none")
                    if "kpis" in info:
                        trip["kpis"] = {k: _plain(v) for k, v in info["kpis"].items()}
                    if role[agent] is policy:
                        records.append(_finish(trip, dt))
        env_episode += 1
    env.close()
    records = records[:episodes]
    # The mean speed of the kept trips' car-steps (trips finished beyond ``episodes`` are dropped
    # from every figure, as the vector backend does)
    kept_steps = sum(r["steps"] for r in records)
    kept_speed = sum(r["mean_speed_mps"] * r["steps"] for r in records)
    return summarize(records, env_episode, kept_speed / max(kept_steps, 1))


MAX_EVAL_WORLDS = 65536
"""The most worlds :func:`evaluate_vector` builds (about 5 GB of engine state)."""


def _check_eval_args(
    episodes: object, seed: object, num_learned: object, opponents: Sequence[Policy], opponent_fraction: object
) -> int:
    """``ValueError`` naming the first bad argument of :func:`evaluate` / :func:`evaluate_vector`;
    returns the seed as ``int``."""
    for name, value in (("episodes", episodes), ("num_learned", num_learned)):
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    if opponents and not (isinstance(opponent_fraction, numbers.Real) and 0.0 < opponent_fraction < 1.0):
        raise ValueError(f"opponent_fraction must be in (0, 1), got {opponent_fraction!r}")
    if seed is None:
        raise ValueError("seed must be an integer in [0, 2**63) (got None: evaluation uses fixed seeds)")
    return check_seed(seed)  # numpy integers as int


def evaluate_vector(
    policy: Policy,
    scenario: str,
    episodes: int = 500,
    seed: int = 0,
    num_learned: int = 4,
    env_config: dict[str, Any] | None = None,
    opponents: Sequence[Policy] = (),
    opponent_fraction: float = 0.25,
    deterministic: bool = True,
) -> dict[str, Any]:
    """Batched evaluation through :func:`mazone.vector_env` (much faster than the PettingZoo env).

    ``ceil(episodes / evaluated cars per world)`` worlds are reset together with ``seed``; the
    first trip of each evaluated row is one episode (rows whose first car has finished keep
    driving, so traffic stays as dense as in training, but are no longer counted). With
    ``opponents``, a seeded ``opponent_fraction`` of the rows is driven by one opponent each
    (round robin) and not counted. Same figures as :func:`evaluate`; ``env_episode`` is the world.
    """
    import mazone

    seed = _check_eval_args(episodes, seed, num_learned, opponents, opponent_fraction)
    fraction = opponent_fraction if opponents else 0.0
    if episodes > MAX_EVAL_WORLDS * num_learned:  # (and no float overflow below)
        raise ValueError(
            f"{episodes} episodes with num_learned={num_learned} need more than the {MAX_EVAL_WORLDS} worlds "
            "the vector backend runs at once"
        )
    num_worlds = max(1, math.ceil(episodes / (num_learned * (1.0 - fraction))))
    if opponents:  # at least one opponent row: round(fraction * rows) >= 1
        num_worlds = max(num_worlds, math.ceil(0.5 / (fraction * num_learned)))
    for _ in range(1024):  # the estimates above are at most a few worlds short (rounding)
        rows = num_worlds * num_learned
        num_opp = round(fraction * rows)
        if rows - num_opp >= episodes and (not opponents or num_opp >= 1):
            break
        num_worlds += 1
    else:  # never reached (the estimates are within a few worlds): not a silently short evaluation
        raise RuntimeError(f"no world count found for {episodes} episodes (num_learned={num_learned}, {fraction=})")
    if num_worlds > MAX_EVAL_WORLDS:
        raise ValueError(
            f"{episodes} episodes with num_learned={num_learned} and opponent_fraction={opponent_fraction} "
            f"need {num_worlds} worlds, more than the {MAX_EVAL_WORLDS} the vector backend runs at once "
            "(fewer episodes, more learned cars per world, or a larger opponent fraction)"
        )
    config = scenario_config(policy_env_config(policy) if env_config is None else env_config)
    venv = mazone.vector_env(scenario, num_worlds=num_worlds, num_learned=num_learned, **config)
    for p in (policy, *opponents):
        p.check_env(venv.config.action_type, venv.obs_dim)
    obs = venv.reset(seed=seed)
    g = torch.Generator().manual_seed(seed)
    perm = torch.randperm(rows, generator=g)
    evaluated = torch.ones(rows, dtype=torch.bool)
    evaluated[perm[:num_opp]] = False
    opp_rows = perm[:num_opp].sort().values
    finished = ~evaluated
    event = torch.zeros(rows, dtype=torch.long)
    steps = torch.zeros(rows, dtype=torch.long)
    returns = torch.zeros(rows, dtype=torch.float64)
    speed_sum = torch.zeros(rows, dtype=torch.float64)
    term_sums: dict[str, torch.Tensor] = {}
    mask = venv.action_mask() if hasattr(venv, "action_mask") else None
    with torch.inference_mode():
        while not bool(finished.all()):
            actions = policy.act(obs, deterministic=deterministic, env=venv, action_mask=mask)
            for i, opponent in enumerate(opponents):
                mine = opp_rows[i :: len(opponents)]
                sub_mask = None if mask is None else mask[mine]
                theirs = opponent.act(obs[mine], deterministic=deterministic, env=venv, action_mask=sub_mask)
                actions = actions.clone()
                actions[mine] = theirs if not opponent.is_scripted else theirs[mine]
            obs, reward, terminated, truncated, info = venv.step(actions)
            mask = info.get("action_mask")
            active = ~finished
            steps += active.long()
            returns += torch.where(active, reward.double(), 0.0)
            speed_sum += torch.where(active, info["speed"].double(), 0.0)
            for name, value in info["reward_terms"].items():
                term_sums.setdefault(name, torch.zeros(rows, dtype=torch.float64))
                term_sums[name] += torch.where(active, value.double(), 0.0)
            done = (terminated | truncated) & active
            event = torch.where(done, info["event"], event)
            finished |= done
    dt = float(venv.dt)
    records = []
    for row in evaluated.nonzero().flatten().tolist()[:episodes]:
        n = int(steps[row])
        records.append(
            {
                "env_episode": row // num_learned,
                "seed": seed,
                "agent": f"row_{row}",
                "event": EVENT_NAMES[int(event[row])],
                "steps": n,
                "return": float(returns[row]),
                "reward_terms": {k: float(v[row]) for k, v in term_sums.items()},
                "time_s": n * dt,
                "mean_speed_mps": float(speed_sum[row]) / max(n, 1),
            }
        )
    kept = torch.tensor([int(r["agent"][4:]) for r in records])
    mean_speed = float(speed_sum[kept].sum() / steps[kept].sum().clamp(min=1))
    return summarize(records, num_worlds, mean_speed)


def summarize(records: list[dict[str, Any]], env_episodes: int, mean_speed: float) -> dict[str, Any]:
    """Aggregate trip records into the ``mazone eval --json`` object."""
    n = len(records)
    events = [r["event"] for r in records]
    arrived = [r["time_s"] for r in records if r["event"] == "arrived"]
    out: dict[str, Any] = {
        "episodes": n,
        "env_episodes": env_episodes,
        "success_rate": events.count("arrived") / n,
        "collision_rate": events.count("collision") / n,
        "off_road_rate": events.count("off_road") / n,
        "timeout_rate": events.count("timeout") / n,
        "mean_time_to_goal_s": float(np.mean(arrived)) if arrived else math.nan,
        "mean_speed_mps": float(mean_speed),
        "mean_return": float(np.mean([r["return"] for r in records])),
        "mean_episode_s": float(np.mean([r["time_s"] for r in records])),
    }
    kpi_names = sorted({k for r in records for k in r.get("kpis", {})})
    if kpi_names:
        kpis: dict[str, float] = {}
        for name in kpi_names:
            values = [r["kpis"][name] for r in records if name in r.get("kpis", {})]
            numeric = [float(v) for v in values if isinstance(v, (bool, int, float))]
            if numeric:
                kpis[name] = float(np.mean(numeric))
        out["kpis"] = kpis
    out["per_episode"] = records
    return out


def _new_trip(env_episode: int, seed: int, agent: str) -> dict[str, Any]:
    return {
        "env_episode": env_episode,
        "seed": seed,
        "agent": agent,
        "event": None,
        "steps": 0,
        "return": 0.0,
        "speed_sum": 0.0,
        "reward_terms": {},
    }


def _finish(trip: dict[str, Any], dt: float) -> dict[str, Any]:
    steps = max(trip["steps"], 1)
    record = {k: v for k, v in trip.items() if k != "speed_sum"}
    record["time_s"] = trip["steps"] * dt
    record["mean_speed_mps"] = trip["speed_sum"] / steps
    return record


def _actions(
    env: DrivingParallelEnv, obs: dict[str, Any], role: dict[str, Policy], deterministic: bool
) -> dict[str, Any]:
    """One batched ``act`` per distinct policy over the agents it drives."""
    actions: dict[str, Any] = {}
    groups: dict[int, list[str]] = {}
    for agent in env.agents:
        groups.setdefault(id(role[agent]), []).append(agent)
    for agents in groups.values():
        policy = role[agents[0]]
        with torch.inference_mode():
            actions.update(policy.act({a: obs[a] for a in agents}, deterministic=deterministic, env=env))
    return actions


def _plain(value: object) -> object:
    """A numpy scalar as the Python number it holds (JSON-ready); anything else as it is."""
    if isinstance(value, (np.generic,)):
        return value.item()
    return value


def load_opponents(specs: Sequence[str], scenario: str) -> list[Policy]:
    """Load opponent policies (checkpoint paths, ``"pretrained"`` or ``"scripted"``)."""
    return [load_policy(spec, scenario) for spec in specs]
