"""Drive a PettingZoo mazone env with a policy and log everything to a :class:`RerunLogger`.

Used by ``mazone record`` and by training (one evaluation rollout every N iterations).

Timeline convention: row ``t`` of the ``step`` timeline shows state ``s_t`` (the vehicles), the
action each learned car chose at ``s_t`` and its attribution, and the speed, reward and reward
terms with which the car *arrived* at ``s_t``. Events (collisions, arrivals, ...) of the
transition ``s_t -> s_{t+1}`` are logged at ``t + 1``, at the car's position in ``s_{t+1}`` (or in
``s_t`` if it left the world). ``steps`` env steps give ``steps + 1`` rows; the last row shows the
action the policy chooses at ``s_steps`` (not executed). When every car is done the env is reset
and the timeline continues.
"""

from __future__ import annotations

import os
import time
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from mazone.explain.attribution import neighbor_slots, resolve_baseline
from mazone.explain.ig import integrated_gradients_refined, policy_output_fn
from mazone.policies.loader import observation_rows
from mazone.viz.frame import RoadDrawing, VehicleEvent, VehicleFrame
from mazone.viz.rerun_logger import RerunLogger

BASELINE_CHOICES = ("auto", "empty_road", "zeros")
"""IG baselines of :func:`record_rollout`; ``auto`` = ``empty_road`` where the env builds it."""


CONTINUOUS_ACTION_NAMES = ("acceleration", "steering")
"""Components of mazone's continuous action (highway-env ``ContinuousAction`` order)."""


@dataclass
class RolloutSummary:
    """What :func:`record_rollout` did.

    Attributes:
        steps: env steps taken.
        episodes: episodes started (``1`` + resets).
        agents: learned agents seen (names restart each episode, so counted per episode).
        events: count per event kind.
        attributions: attribution overlays logged (one per agent and step).
        seconds: wall time [s].

    """

    steps: int
    episodes: int
    agents: int
    events: dict[str, int] = field(default_factory=dict)
    attributions: int = 0
    baseline: str | None = None
    seconds: float = 0.0


def _lookup_xy(frame: VehicleFrame, ids: np.ndarray) -> np.ndarray:
    """Positions ``[..., 2]`` [m] of vehicle ``ids`` in ``frame``; NaN where absent or ``-1``."""
    xy = np.full((*ids.shape, 2), np.nan)
    if frame.num_vehicles == 0:
        return xy
    order = np.argsort(frame.id)
    sorted_ids = frame.id[order]
    pos = np.minimum(np.searchsorted(sorted_ids, ids), sorted_ids.shape[0] - 1)
    found = (sorted_ids[pos] == ids) & (ids >= 0)
    src = order[pos[found]]
    xy[found] = np.stack([frame.x[src], frame.y[src]], axis=-1)
    return xy


def _decision_text(action: np.ndarray | int, action_names: tuple[str, ...], prob: float | None) -> str:
    if prob is not None:
        label = action_names[int(action)] if int(action) < len(action_names) else str(action)
        return f"{label} (p={prob:.2f})"
    return ", ".join(f"{n} {v:+.2f}" for n, v in zip(action_names, np.ravel(action), strict=False))


class _Explainer:
    """Integrated Gradients of one policy on batches of PettingZoo observations."""

    def __init__(self, policy: Any, raw_env: Any, baseline: str, ig_steps: int, explain_output: int) -> None:
        if policy.actor is None:
            raise ValueError("attributions need a network policy; 'scripted' has none")
        self.discrete = bool(policy.discrete)
        self.fn = policy_output_fn(policy.actor, policy.action_type)
        self.slots = neighbor_slots(raw_env.observation_layout)
        self.feature_names = tuple(raw_env.feature_names)
        obs_dim = len(self.feature_names)
        if baseline == "auto":
            baseline = "empty_road" if hasattr(raw_env, "baseline_observation") else "zeros"
        self.baseline_name = baseline
        self.baseline = resolve_baseline(baseline, obs_dim, venv=raw_env)
        self.ig_steps = ig_steps
        self.explain_output = explain_output

    def __call__(
        self, x: np.ndarray, mask: np.ndarray | None, actions: list[Any], neighbor_ids: np.ndarray
    ) -> dict[str, np.ndarray]:
        xt = torch.from_numpy(x)
        extra = (torch.from_numpy(mask),) if (mask is not None and self.discrete) else ()
        if self.discrete:
            target: int | torch.Tensor = torch.as_tensor(np.asarray(actions, dtype=np.int64))
        else:
            target = self.explain_output
        # (refined up to 16x the points where the first pass has not converged, as in
        # ``mazone explain``: the overlays are the decisions' shares of the attribution mass)
        attr, delta, _ = integrated_gradients_refined(
            self.fn, xt, self.baseline, steps=self.ig_steps, target=target, extra_args=extra
        )
        # a slot's share sums |attribution| over its features: signed sums would let a car's
        # dx and dy contributions cancel and hide a car the policy clearly reacts to
        magnitude = attr.abs().numpy()
        total = np.maximum(magnitude.sum(-1), 1e-12)
        shares = np.stack([magnitude[:, sl].sum(-1) for sl in self.slots], axis=-1) / total[:, None]
        shares[neighbor_ids < 0] = np.nan
        out = {"attr": attr.numpy(), "shares": shares, "delta": delta.numpy()}
        if self.discrete:
            with torch.no_grad():
                out["probs"] = self.fn(xt, *extra).numpy()
        return out


def record_rollout(
    env: Any,
    policy: Any,
    logger: RerunLogger,
    steps: int,
    *,
    seed: int | None = None,
    attributions: bool = False,
    ig_steps: int = 32,
    baseline: str = "auto",
    explain_output: int = 0,
    deterministic: bool = True,
) -> RolloutSummary:
    """Run ``policy`` in ``env`` for ``steps`` steps, logging road, cars, series and overlays.

    Args:
        env: a mazone PettingZoo ``ParallelEnv`` (its ``unwrapped`` has ``road_drawing()``,
            ``vehicle_frame()``, ``feature_names``, ``observation_layout``).
        policy: a :class:`mazone.policies.loader.Policy` (``act``, ``actor``, ``action_type``,
            ``discrete``); ``scripted`` drives the learned cars with ``env.scripted_actions()``.
        logger: where to log; the caller closes it.
        steps: env steps, ``>= 1``.
        seed: reset seed of the first episode.
        attributions: log Integrated Gradients overlays, bar chart and decision text.
        ig_steps: IG quadrature points, ``>= 1``.
        baseline: one of :data:`BASELINE_CHOICES`.
        explain_output: for continuous policies, the action component explained (0 = first);
            discrete policies explain the probability of the chosen action.
        deterministic: mean / most likely action instead of a sample.

    Returns:
        A :class:`RolloutSummary`.

    """
    if not (isinstance(steps, int) and steps >= 1):
        raise ValueError(f"steps must be an int >= 1, got {steps!r}")
    if not (isinstance(ig_steps, int) and ig_steps >= 1):
        raise ValueError(f"ig_steps must be an int >= 1, got {ig_steps!r}")
    if baseline not in BASELINE_CHOICES:
        raise ValueError(f"baseline must be one of {BASELINE_CHOICES}, got {baseline!r}")
    raw = env.unwrapped
    explainer = _Explainer(policy, raw, baseline, ig_steps, explain_output) if attributions else None
    start = time.perf_counter()
    obs, infos = env.reset(seed=seed)
    action_names = _action_names(env, bool(policy.discrete))
    if explainer is not None and not explainer.discrete:
        n_out = len(action_names)
        if not 0 <= explain_output < n_out:
            raise ValueError(f"explain_output must be in [0, {n_out - 1}], got {explain_output}")
    drawing = raw.road_drawing()
    logger.log_road(drawing, view_bounds=_view_bounds(drawing, raw.vehicle_frame()))
    if explainer is not None:
        logger.log_message(0, f"Integrated Gradients: {ig_steps} steps, baseline {explainer.baseline_name!r}")
    rewards: dict[str, float] = {}
    finished: list[tuple[str, Mapping[str, Any]]] = []  # done on the last transition
    with_events: list[tuple[str, Mapping[str, Any]]] = []
    prev_frame: VehicleFrame | None = None
    seen: set[tuple[int, str]] = set()  # (episode, agent): names restart every episode
    event_counts: Counter[str] = Counter()
    episodes, n_attr = 1, 0
    for t in range(steps + 1):
        frame = raw.vehicle_frame()
        events = _events(with_events, frame, prev_frame)
        event_counts.update(e.kind for e in events)
        agents = [a for a in env.agents if a in obs]
        seen.update((episodes, a) for a in agents)
        actions: dict[str, Any] = {}
        if agents:  # also on the last row: what the policy would do next (not executed)
            actions = policy.act({a: obs[a] for a in agents}, deterministic=deterministic, env=env)
        values = {n: {**_agent_values(i, rewards.get(n)), "done": True} for n, i in finished}
        for a in agents:
            values[a] = _agent_values(infos.get(a, {}), rewards.get(a))
            if a in actions:
                values[a]["action"] = np.atleast_1d(np.asarray(actions[a], dtype=np.float64))
                if policy.discrete:
                    values[a]["action_names"] = ["index"]
                elif action_names:
                    values[a]["action_names"] = list(action_names)
        explained = None
        if explainer is not None and actions:
            x, mask = observation_rows(obs, agents)
            nb_ids = np.stack([np.asarray(infos[a]["neighbor_ids"], np.int64) for a in agents])
            explained = explainer(x, mask, [actions[a] for a in agents], nb_ids)
            for i, a in enumerate(agents):
                if "probs" in explained:
                    values[a]["action_probs"] = explained["probs"][i]
                    if action_names:
                        values[a]["action_labels"] = list(action_names)
        logger.log_step(t, frame, values, events)
        if explained is not None:
            vids = [int(infos[a].get("vehicle_id", raw.agent_vehicle_ids[a])) for a in agents]
            ego_xy = _lookup_xy(frame, np.asarray(vids, dtype=np.int64))
            nb_xy = _lookup_xy(frame, nb_ids)
            for i, a in enumerate(agents):
                probs = explained.get("probs")
                prob = None if probs is None else float(probs[i, int(actions[a])])
                text = _decision_text(actions[a], action_names, prob)
                logger.log_attribution(
                    t,
                    a,
                    ego_xy[i],
                    nb_xy[i],
                    explained["shares"][i],
                    explainer.feature_names,
                    explained["attr"][i],
                    text,
                    convergence_delta=float(explained["delta"][i]),
                )
                n_attr += 1
        if t == steps:
            break
        if not agents:
            obs, infos = env.reset()
            episodes += 1
            logger.reset_trails()
            logger.log_message(t + 1, f"episode {episodes} starts")
            finished, with_events, rewards, prev_frame = [], [], {}, None
            continue
        obs, step_rewards, terms, truncs, infos = env.step(actions)
        rewards = {a: float(r) for a, r in step_rewards.items()}
        finished = [(a, infos.get(a, {})) for a in agents if terms.get(a) or truncs.get(a)]
        with_events = [(a, infos[a]) for a in agents if infos.get(a, {}).get("event")]
        prev_frame = frame
    return RolloutSummary(
        steps=steps,
        episodes=episodes,
        agents=len(seen),
        events=dict(event_counts),
        attributions=n_attr,
        baseline=explainer.baseline_name if explainer is not None else None,
        seconds=time.perf_counter() - start,
    )


def record_policy(
    policy: Any,
    scenario: str,
    out: str | os.PathLike[str],
    steps: int,
    *,
    num_learned: int | None = None,
    env_config: Mapping[str, Any] | None = None,
    **rollout_kwargs: Any,
) -> RolloutSummary:
    """Record ``policy`` driving a fresh ``mazone.envs.<scenario>_v0`` env into the ``.rrd`` ``out``.

    For training loops (one evaluation recording every N iterations) and ``mazone record``.

    Args:
        policy: a :class:`mazone.policies.loader.Policy`.
        scenario: a registered scenario name.
        out: the ``.rrd`` file (written atomically on return).
        steps: env steps.
        num_learned: learned cars (default: the scenario's).
        env_config: scenario config overrides on top of the config the policy was trained with
            (``mazone.policies.eval.policy_env_config``).
        **rollout_kwargs: passed to :func:`record_rollout` (``seed``, ``attributions``, ...).
    """
    from mazone.envs import scenario_module
    from mazone.policies.eval import policy_env_config

    env_module = scenario_module(scenario)
    config = policy_env_config(policy, dict(env_config or {}))
    if num_learned is not None:
        config["num_learned"] = num_learned
    env = env_module.parallel_env(**config)
    try:
        with RerunLogger(out, application_id=f"mazone_{scenario}") as logger:
            return record_rollout(env, policy, logger, steps, **rollout_kwargs)
    finally:
        env.close()


def _action_names(env: Any, discrete: bool) -> tuple[str, ...]:
    """``env.unwrapped.action_names`` if the env names its actions, else generic names.

    Continuous 2-d actions default to :data:`CONTINUOUS_ACTION_NAMES`; others to ``a0, a1, ...``
    (continuous) or ``0, 1, ...`` (discrete).
    """
    names = tuple(getattr(env.unwrapped, "action_names", ()) or ())
    if names or not env.agents:
        return names
    space = env.action_space(env.agents[0])
    if discrete:
        return tuple(str(i) for i in range(int(space.n)))
    dim = int(np.prod(space.shape))
    return CONTINUOUS_ACTION_NAMES if dim == 2 else tuple(f"a{i}" for i in range(dim))


def _agent_values(info: Mapping[str, Any], reward: float | None) -> dict[str, Any]:
    v: dict[str, Any] = {}
    if "vehicle_id" in info:
        v["vehicle_id"] = int(info["vehicle_id"])
    if "speed" in info:
        v["speed"] = float(info["speed"])
    if reward is not None:  # (a reset's infos hold zero terms and no reward: nothing was earned)
        if info.get("reward_terms"):
            v["reward_terms"] = {k: float(x) for k, x in info["reward_terms"].items()}
        v["reward"] = reward
    return v


def _events(
    with_events: list[tuple[str, Mapping[str, Any]]],
    frame: VehicleFrame,
    prev_frame: VehicleFrame | None,
) -> list[VehicleEvent]:
    """Events of the last transition, placed where the car is now (or was, if it left)."""
    out = []
    for name, info in with_events:
        kind = info["event"]
        if "vehicle_id" not in info:
            continue
        vid = np.asarray([int(info["vehicle_id"])], dtype=np.int64)
        xy = _lookup_xy(frame, vid)[0]
        if not np.all(np.isfinite(xy)) and prev_frame is not None:
            xy = _lookup_xy(prev_frame, vid)[0]
        if np.all(np.isfinite(xy)):
            out.append(VehicleEvent(str(kind), int(vid[0]), float(xy[0]), float(xy[1]), name))
    return out


def _view_bounds(drawing: RoadDrawing, frame: VehicleFrame) -> tuple[float, float, float, float]:
    """The area the top-down view opens on: the vehicles at reset plus 25 m, within the road."""
    x0, y0, x1, y1 = drawing.bounds
    if frame.num_vehicles == 0:
        return drawing.bounds
    margin = 25.0
    return (
        max(x0, float(frame.x.min()) - margin),
        max(y0, float(frame.y.min()) - margin),
        min(x1, float(frame.x.max()) + margin),
        min(y1, float(frame.y.max()) + margin),
    )
