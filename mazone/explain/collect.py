"""Collect decision samples from a policy and attribute them (the highway paper's section 4.4).

:func:`rollout` drives a :class:`mazone.vector.VectorEnv` (contract in ``docs/engine_api.md``)
with the policy and keeps every ``every``-th step of each car (a per-row counter restarts when a
new car enters the row, with a random phase per row so rows do not sample in lockstep): the
paper's thinning for temporal independence. :func:`attribute` then computes, for every kept
sample, the policy output (action probabilities, or the action mean), the explained target and its
Integrated Gradients against the baseline, and the per-neighbour attributions.

Explained target: for a discrete policy the probability of the action taken; for a continuous
policy the mean of action dimension ``action_dim`` (0 = acceleration). Action groups: the taken
action for discrete policies; for continuous ones the band of the explained mean
(:func:`continuous_groups`; for the acceleration ``brake`` below ``-threshold``, ``accelerate``
above ``+threshold``, ``cruise`` between). Discreteness comes from ``policy.discrete`` when the
policy has it, else from the action type (:func:`mazone.explain.ig.is_discrete_action_type`).

Policy interface (duck-typed; :func:`mazone.policies.loader.load_policy` provides it):
``.actor`` (module: obs [N, F] -> action mean [N, A] or logits [N, n]), ``.action_type``
(``"continuous"`` or a discrete type), ``.act(obs, deterministic=True[, action_mask=...])``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import torch
from torch import Tensor

from mazone.explain.attribution import neighbor_slots, object_attributions, resolve_baseline
from mazone.explain.ig import integrated_gradients_refined, is_discrete_action_type, policy_output_fn

__all__ = [
    "CONTINUOUS_GROUPS",
    "Samples",
    "attribute",
    "collect_samples",
    "band_names",
    "continuous_groups",
    "rollout",
]

CONTINUOUS_GROUPS: tuple[str, ...] = ("brake", "cruise", "accelerate")


@dataclass
class Samples:
    """Attributed decision samples (numpy arrays, N samples, F features, K neighbour slots).

    Attributes:
        feature_names: F names.
        observation_layout: name -> slice of the observation.
        feature_low, feature_high: [F] raw-unit range of each feature.
        action_type: the engine action type (``"continuous"``, ``"acc"``, ``"meta"``, ...).
        discrete: whether actions are indices (probabilities explained) or continuous.
        output_names: O names of the policy outputs (actions, or action dimensions).
        explained: what the attributions explain, in words.
        explained_output: the explained output column (continuous: the action dimension), or
            None when it is the action taken by each sample (discrete).
        obs: [N, F] normalized observations.
        raw: [N, F] raw feature values in physical units: the env's ``raw_observation()`` when
            it has one (``raw_from_env``), else ``low + (obs + 1) / 2 * (high - low)``.
        raw_from_env: whether ``raw`` was measured by the env (independently of ``obs``).
        actions: [N, A] actions taken (continuous) or [N] action indices.
        outputs: [N, O] action probabilities (discrete) or action means (continuous).
        target_value: [N] the explained output of each sample.
        attributions: [N, F] IG attributions (units of the explained output).
        delta: [N] convergence delta.
        groups: [N] action-group index, into ``group_names``.
        group_names: names of the action groups.
        neighbor_ids: [N, K] vehicle id in each neighbour slot (-1 = empty).
        slot_attributions: [N, K] summed attribution of each neighbour slot.
        row: [N] env row of the sample; step: [N] env step it was taken at.
        baseline: [F] the IG baseline (normalized units); baseline_name: its name.
        steps: IG quadrature points (the first pass).
        action_mask: [N, n] allowed actions (discrete with a mask) or None.
        precision: the IG arithmetic (``"float32"`` or ``"bfloat16"``).

    """

    feature_names: tuple[str, ...]
    observation_layout: dict[str, slice]
    feature_low: np.ndarray
    feature_high: np.ndarray
    action_type: str
    discrete: bool
    output_names: tuple[str, ...]
    explained: str
    explained_output: int | None
    obs: np.ndarray
    raw: np.ndarray
    raw_from_env: bool
    actions: np.ndarray
    outputs: np.ndarray
    target_value: np.ndarray
    attributions: np.ndarray
    delta: np.ndarray
    groups: np.ndarray
    group_names: tuple[str, ...]
    neighbor_ids: np.ndarray
    slot_attributions: np.ndarray
    row: np.ndarray
    step: np.ndarray
    baseline: np.ndarray
    baseline_name: str
    steps: int
    action_mask: np.ndarray | None = None
    precision: str = "float32"
    meta: dict[str, object] = field(default_factory=dict)
    ig_steps: np.ndarray | None = None
    """[N] quadrature points each sample's attributions used (``steps``, or more where the first
    pass had not converged: :func:`mazone.explain.ig.integrated_gradients_refined`)."""
    max_steps: int | None = None
    """The most points a sample could get (``steps``: no refinement)."""

    def __len__(self) -> int:
        return int(self.obs.shape[0])


def band_names(output_name: str, threshold: float = 0.1) -> tuple[str, ...]:
    """Names of the three bands of :func:`continuous_groups` for an explained output.

    :data:`CONTINUOUS_GROUPS` for an acceleration output, else e.g. ``("steering < -0.1",
    "|steering| <= 0.1", "steering > 0.1")``.
    """
    if output_name in ("acceleration", "accel"):
        return CONTINUOUS_GROUPS
    return (f"{output_name} < -{threshold:g}", f"|{output_name}| <= {threshold:g}", f"{output_name} > {threshold:g}")


def continuous_groups(values: np.ndarray, threshold: float = 0.1) -> np.ndarray:
    """Band index (0 below ``-threshold``, 2 above ``threshold``, else 1) of values [N] in [-1, 1].

    For the acceleration the bands are :data:`CONTINUOUS_GROUPS` (brake, cruise, accelerate).
    """
    if not 0.0 <= threshold < 1.0:
        raise ValueError(f"threshold must be in [0, 1), got {threshold}")
    values = np.asarray(values)
    return np.where(values < -threshold, 0, np.where(values > threshold, 2, 1)).astype(np.int64)


def _act(policy: object, obs: Tensor, mask: Tensor | None, deterministic: bool) -> Tensor:
    if mask is None:
        return policy.act(obs, deterministic=deterministic)
    return policy.act(obs, deterministic=deterministic, action_mask=mask)


def rollout(
    venv: object,
    policy: object,
    num_samples: int,
    every: int = 10,
    seed: int | None = None,
    deterministic: bool = True,
    progress: bool = True,
    max_steps: int | None = None,
) -> dict[str, np.ndarray | None]:
    """Drive ``venv`` with ``policy`` and keep every ``every``-th step of each car.

    Args:
        venv: a VectorEnv (``reset``, ``step``, ``neighbor_ids``, ``num_envs``).
        policy: see the module docstring.
        num_samples: samples to keep (>= 1).
        every: thinning period [steps] (>= 1).
        seed: reset seed (also seeds the per-row phases).
        deterministic: act with the most likely action / the mean (else sample).
        progress: tqdm progress bar.
        max_steps: env steps after which collection gives up (default: 20 times the steps a
            full sampling rate would need, plus 100 thinning periods).

    Returns:
        ``obs [N, F]``, ``raw [N, F]`` (the env's ``raw_observation()`` in physical units, or
        None when the env has none), ``actions``, ``neighbor_ids [N, K]``, ``action_mask``
        ([N, n] for a discrete env: its mask (``venv.action_mask()`` after the reset, then
        ``info["action_mask"]``), all True where the env reports none; None if continuous),
        ``row [N]``, ``step [N]`` as numpy arrays, N = ``num_samples``.

    """
    if not isinstance(num_samples, int) or num_samples < 1:
        raise ValueError(f"num_samples must be an int >= 1, got {num_samples!r}")
    if not isinstance(every, int) or every < 1:
        raise ValueError(f"every must be an int >= 1, got {every!r}")
    num_rows = int(venv.num_envs)
    if num_rows < 1:
        raise ValueError("venv must have at least one learned row (num_learned >= 1)")
    if max_steps is None:
        max_steps = 20 * every * (-(-num_samples // num_rows)) + 100 * every
    num_actions = getattr(venv, "num_actions", None)
    gen = torch.Generator().manual_seed(0 if seed is None else int(seed))
    phase = torch.randint(0, every, (num_rows,), generator=gen)
    age = torch.zeros(num_rows, dtype=torch.long)
    obs = venv.reset(seed=seed)
    mask_fn = getattr(venv, "action_mask", None)
    mask: Tensor | None = mask_fn() if callable(mask_fn) else None
    raw_fn = getattr(venv, "raw_observation", None)
    parts: dict[str, list[np.ndarray]] = {
        k: [] for k in ("obs", "raw", "actions", "neighbor_ids", "mask", "row", "step")
    }
    kept = 0
    step = 0
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=num_samples, desc="collecting samples", unit="sample")
    while kept < num_samples:
        if step >= max_steps:
            raise RuntimeError(
                f"collected only {kept} of {num_samples} samples in {step} env "
                f"steps: cars finish before their sampling phase (every={every})"
            )
        actions = _act(policy, obs, mask, deterministic)
        keep = torch.nonzero((age + phase) % every == 0).squeeze(1).cpu()
        if keep.numel():
            ids = venv.neighbor_ids().cpu()
            parts["obs"].append(obs.cpu()[keep].numpy())
            if raw_fn is not None:
                parts["raw"].append(raw_fn().cpu()[keep].numpy())
            parts["actions"].append(actions.detach().cpu()[keep].numpy())
            parts["neighbor_ids"].append(ids[keep].numpy())
            if num_actions:
                allowed = (
                    mask.cpu()[keep] if mask is not None else torch.ones(keep.numel(), num_actions, dtype=torch.bool)
                )
                parts["mask"].append(allowed.numpy())
            parts["row"].append(keep.numpy())
            parts["step"].append(np.full(keep.numel(), step))
            kept += keep.numel()
            if bar is not None:
                bar.update(min(keep.numel(), num_samples - bar.n))
        obs, _, terminated, truncated, info = venv.step(actions)
        done = (terminated | truncated).cpu()
        age = torch.where(done, torch.zeros_like(age), age + 1)
        mask = info.get("action_mask") if isinstance(info, dict) else None
        step += 1
    if bar is not None:
        bar.close()
    out: dict[str, np.ndarray | None] = {
        k: np.concatenate(v)[:num_samples] for k, v in parts.items() if k not in ("mask", "raw")
    }
    out["raw"] = np.concatenate(parts["raw"])[:num_samples] if raw_fn is not None else None
    out["action_mask"] = np.concatenate(parts["mask"])[:num_samples] if num_actions else None
    return out


class ActionTyped(Protocol):
    """What :func:`policy_is_discrete` reads: a policy's ``action_type`` (and, where it has one,
    its ``discrete`` flag)."""

    action_type: str


def policy_is_discrete(policy: ActionTyped) -> bool:
    """The policy's ``discrete`` flag, else whether its ``action_type`` is discrete."""
    flag = getattr(policy, "discrete", None)
    return bool(flag) if flag is not None else is_discrete_action_type(str(policy.action_type))


def attribute(
    data: dict[str, np.ndarray | None],
    policy: object,
    venv: object,
    baseline: str | Tensor = "empty_road",
    steps: int = 50,
    action_dim: int = 0,
    group_threshold: float = 0.1,
    batch_size: int | None = None,
    precision: str = "float32",
    progress: bool = True,
    max_steps: int | None = None,
) -> Samples:
    """Integrated Gradients of the policy's decision for every collected sample.

    Args:
        data: the output of :func:`rollout`.
        policy: see the module docstring.
        venv: the env the samples come from (feature names, ranges, layout, baselines).
        baseline: ``"empty_road"``, ``"zeros"``, a tensor [F] or a callable (see
            :func:`mazone.explain.attribution.resolve_baseline`).
        steps: IG quadrature points.
        action_dim: explained action dimension of a continuous policy.
        max_steps: the samples whose IG has not converged with ``steps`` points (``|delta| >
            5 % of the summed absolute attributions + 1e-3``) are integrated again with 4x the points, up to
            this many (default ``16 * steps``; ``steps``: no refinement).
        group_threshold: |normalized acceleration| of the ``cruise`` band (continuous).
        batch_size: IG samples per network call (default: automatic).
        precision: IG arithmetic (``"float32"`` or ``"bfloat16"``).
        progress: tqdm progress bar.

    """
    actor = getattr(policy, "actor", None)
    if actor is None:
        raise ValueError("policy has no actor network (a 'scripted' policy cannot be explained)")
    action_type = str(policy.action_type)
    feature_names = tuple(venv.feature_names)
    layout = dict(venv.observation_layout)
    low = np.asarray(venv.feature_low, dtype=np.float64)
    high = np.asarray(venv.feature_high, dtype=np.float64)
    obs_np = np.asarray(data["obs"], dtype=np.float32)
    params = list(actor.parameters()) if isinstance(actor, torch.nn.Module) else []
    device = params[0].device if params else torch.device("cpu")
    x = torch.from_numpy(obs_np).to(device)
    base = resolve_baseline(baseline, x.shape[1], venv).to(device)
    discrete = policy_is_discrete(policy)
    fn = policy_output_fn(actor, discrete=discrete)
    mask_np = data.get("action_mask")
    extra = () if mask_np is None else (torch.from_numpy(np.asarray(mask_np, dtype=bool)).to(device),)
    with torch.no_grad():
        outputs = fn(x, *extra).cpu()
    actions = np.asarray(data["actions"])
    if discrete:
        chosen = torch.as_tensor(actions.reshape(len(actions), -1)[:, 0], dtype=torch.long)
        target: int | Tensor = chosen.to(device)
        names = getattr(venv, "action_names", None)
        output_names = tuple(names) if names else tuple(f"action_{i}" for i in range(outputs.shape[1]))
        groups = chosen.numpy()
        group_names = output_names
        explained = "probability of the action taken"
        target_value = outputs.gather(1, chosen[:, None]).squeeze(1)
    else:
        if not 0 <= action_dim < outputs.shape[1]:
            raise ValueError(f"action_dim must be in [0, {outputs.shape[1]}), got {action_dim}")
        target = action_dim
        names = getattr(venv, "action_names", None)
        if names and len(names) == outputs.shape[1]:
            output_names = tuple(names)
        elif outputs.shape[1] == 2:
            output_names = ("accel", "steer")
        else:
            output_names = tuple(f"action_{i}" for i in range(outputs.shape[1]))
        target_value = outputs[:, action_dim]
        groups = continuous_groups(target_value.numpy(), group_threshold)
        group_names = band_names(output_names[action_dim], group_threshold)
        explained = f"mean of action dimension {action_dim} ({output_names[action_dim]})"
    max_steps = 16 * steps if max_steps is None else max_steps
    attr, delta, used = integrated_gradients_refined(
        fn,
        x,
        base,
        steps=steps,
        max_steps=max_steps,
        target=target,
        batch_size=batch_size,
        extra_args=extra,
        progress=progress,
        precision=precision,
    )
    attr, delta = attr.cpu(), delta.cpu()
    ids = np.asarray(data["neighbor_ids"], dtype=np.int64)
    if neighbor_slots(layout):
        slot_attr = object_attributions(attr, layout, torch.from_numpy(ids))[0].numpy()
    else:
        slot_attr = np.zeros((len(obs_np), 0), dtype=np.float32)
    env_raw = data.get("raw")
    if env_raw is not None:
        raw = np.asarray(env_raw, dtype=np.float64)
    else:
        raw = low + (obs_np.astype(np.float64) + 1.0) / 2.0 * (high - low)
    return Samples(
        feature_names=feature_names,
        observation_layout=layout,
        feature_low=low,
        feature_high=high,
        action_type=action_type,
        discrete=discrete,
        output_names=tuple(output_names),
        explained=explained,
        explained_output=None if discrete else action_dim,
        obs=obs_np,
        raw=raw,
        raw_from_env=env_raw is not None,
        actions=actions,
        outputs=outputs.numpy(),
        target_value=target_value.numpy(),
        attributions=attr.numpy(),
        delta=delta.numpy(),
        groups=np.asarray(groups, dtype=np.int64),
        group_names=tuple(group_names),
        neighbor_ids=ids,
        slot_attributions=slot_attr,
        row=np.asarray(data["row"], dtype=np.int64),
        step=np.asarray(data["step"], dtype=np.int64),
        baseline=base.cpu().numpy(),
        baseline_name=baseline if isinstance(baseline, str) else "user",
        steps=steps,
        action_mask=None if mask_np is None else np.asarray(mask_np, dtype=bool),
        precision=precision,
        ig_steps=used.numpy(),
        max_steps=max_steps,
    )


def collect_samples(
    venv: object,
    policy: object,
    num_samples: int,
    baseline: str | Tensor = "empty_road",
    steps: int = 50,
    every: int = 10,
    seed: int | None = None,
    action_dim: int = 0,
    deterministic: bool = True,
    precision: str = "float32",
    progress: bool = True,
    max_steps: int | None = None,
) -> Samples:
    """:func:`rollout` then :func:`attribute` (see both for the arguments)."""
    data = rollout(venv, policy, num_samples, every=every, seed=seed, deterministic=deterministic, progress=progress)
    return attribute(
        data,
        policy,
        venv,
        baseline=baseline,
        steps=steps,
        action_dim=action_dim,
        precision=precision,
        progress=progress,
        max_steps=max_steps,
    )
