"""Baselines for Integrated Gradients and the grouping of feature attributions into objects.

Baselines (:func:`resolve_baseline`), all in normalized observation units ([-1, 1]):

- ``"empty_road"``: the highway paper's neutral input: the ego at the speed limit with zero
  acceleration and no other vehicles. The scenario builds it: ``venv.baseline_observation(
  "empty_road") -> Tensor[F]``.
- ``"zeros"``: the all-zero observation (the *middle* of every feature's raw range, not raw 0).
- a tensor [F] or a callable returning one (user-supplied).

Per-object attribution (:func:`object_attributions`): the attribution of a neighbor slot is the sum
of its features' attributions; ``neighbor_ids`` maps the slot to the vehicle it held (-1 = empty).
:func:`aggregate_slots` sums each characteristic neighbor parameter (e.g. the longitudinal gap)
over all slots, as the paper does for objects and road markers before its statistics.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "BASELINES",
    "aggregate_slots",
    "neighbor_slots",
    "object_attributions",
    "resolve_baseline",
]

BASELINES: tuple[str, ...] = ("empty_road", "zeros")

_NEIGHBOR_KEY = re.compile(r"^neighbor_(\d+)$")


def resolve_baseline(
    spec: str | Tensor | Callable[[], Tensor], obs_dim: int, venv: object | None = None
) -> Tensor:
    """The baseline observation [obs_dim] (float32) for ``spec``.

    Args:
        spec: ``"empty_road"`` (needs ``venv.baseline_observation``), ``"zeros"``, a tensor [F] or
            a zero-argument callable returning one.
        obs_dim: observation width F.
        venv: the environment that builds scenario baselines (for ``"empty_road"``).

    """
    if isinstance(spec, str):
        if spec == "zeros":
            return torch.zeros(obs_dim)
        if spec == "empty_road":
            build = getattr(venv, "baseline_observation", None)
            if build is None:
                raise ValueError(
                    "baseline 'empty_road' needs an env with baseline_observation('empty_road'); "
                    "pass baseline='zeros' or a tensor instead"
                )
            value = build("empty_road")
        else:
            raise ValueError(f"baseline must be one of {BASELINES}, a tensor or a callable, "
                             f"got {spec!r}")
    elif isinstance(spec, Tensor):
        value = spec
    elif callable(spec):
        value = spec()
    else:
        raise ValueError(f"baseline must be one of {BASELINES}, a tensor or a callable, got "
                         f"{type(spec).__name__}")
    value = torch.as_tensor(value, dtype=torch.float32).detach().cpu()
    if value.shape != (obs_dim,):
        raise ValueError(f"baseline must have shape [{obs_dim}], got {tuple(value.shape)}")
    if not torch.isfinite(value).all():
        raise ValueError("baseline must be finite")
    return value


def neighbor_slots(observation_layout: Mapping[str, slice]) -> list[slice]:
    """The slices of ``"neighbor_0"`` .. ``"neighbor_{K-1}"``, in slot order (validated)."""
    found = {int(m.group(1)): sl for key, sl in observation_layout.items()
             if (m := _NEIGHBOR_KEY.match(key))}
    if sorted(found) != list(range(len(found))):
        raise ValueError(f"observation_layout neighbor slots must be neighbor_0..neighbor_K-1, "
                         f"got {sorted(found)}")
    slots = [found[k] for k in range(len(found))]
    widths = {sl.stop - sl.start for sl in slots}
    if len(widths) > 1:
        raise ValueError(f"observation_layout neighbor slots must have equal widths, got {widths}")
    return slots


def object_attributions(
    attributions: Tensor, observation_layout: Mapping[str, slice], neighbor_ids: Tensor
) -> tuple[Tensor, Tensor]:
    """Attribution of each neighbor slot, with the vehicle id it held.

    Args:
        attributions: [N, F] feature attributions.
        observation_layout: name -> slice of the observation (``neighbor_0`` .. ``neighbor_{K-1}``).
        neighbor_ids: LongTensor [N, K] (-1 = empty slot).

    Returns:
        ``(slot_attr [N, K], ids [N, K])``: the sum of each slot's feature attributions (0 for an
        empty slot, whose padding carries no vehicle) and the vehicle ids.

    """
    slots = neighbor_slots(observation_layout)
    if neighbor_ids.shape != (attributions.shape[0], len(slots)):
        raise ValueError(f"neighbor_ids must be [{attributions.shape[0]}, {len(slots)}], "
                         f"got {tuple(neighbor_ids.shape)}")
    membership = torch.zeros(attributions.shape[1], len(slots), dtype=attributions.dtype,
                             device=attributions.device)
    for k, sl in enumerate(slots):
        membership[sl, k] = 1.0
    ids = neighbor_ids.to(attributions.device)
    slot_attr = (attributions @ membership) * (ids >= 0)
    return slot_attr, ids


def aggregate_slots(
    values: np.ndarray, feature_names: Sequence[str], observation_layout: Mapping[str, slice]
) -> tuple[np.ndarray, list[str], list[list[int]]]:
    """Sum the j-th feature of every neighbor slot into one column (other features unchanged).

    The aggregated column is named after slot 0's feature with ``neighbor_0`` replaced by
    ``neighbors`` (e.g. ``neighbor_0_dx`` -> ``neighbors_dx``), or ``neighbors_<j>`` when the names
    do not carry the slot token. Columns keep the observation order (the aggregate sits where slot
    0 was).

    Args:
        values: [N, F] per-feature values (e.g. normalized attributions).
        feature_names: F names.
        observation_layout: name -> slice (neighbor slots as in :func:`neighbor_slots`).

    Returns:
        ``(aggregated [N, F'], names [F'], members)``: ``members[j]`` lists the indices of the
        original features summed into column j.

    """
    if values.shape[1] != len(feature_names):
        raise ValueError(f"values has {values.shape[1]} columns but feature_names has "
                         f"{len(feature_names)}")
    slots = neighbor_slots(observation_layout)
    if not slots:
        return values, list(feature_names), [[i] for i in range(len(feature_names))]
    if slots[0].stop <= slots[0].start:
        raise ValueError("observation_layout neighbor slots must not be empty")
    in_slot = np.zeros(len(feature_names), dtype=bool)
    for sl in slots:
        in_slot[sl] = True
    members: list[list[int]] = []
    names: list[str] = []
    for i, name in enumerate(feature_names):
        if not in_slot[i]:
            members.append([i])
            names.append(name)
        elif slots[0].start <= i < slots[0].stop:
            j = i - slots[0].start
            members.append([sl.start + j for sl in slots])
            merged = name.replace("neighbor_0", "neighbors")
            names.append(merged if merged != name else f"neighbors_{j}")
    columns = [values[:, m].sum(axis=1) for m in members]
    return np.stack(columns, axis=1), names, members
