"""Baselines for Integrated Gradients and the grouping of feature attributions into objects.

Baselines (:func:`resolve_baseline`), all in normalized observation units ([-1, 1]):

- ``"empty_road"``: the highway paper's neutral input: the ego at the speed limit with zero
  acceleration and no other vehicles. The scenario builds it: ``venv.baseline_observation(
  "empty_road") -> Tensor[F]``.
- ``"zeros"``: the all-zero observation (the *middle* of every feature's raw range, not raw 0).
- a tensor [F] or a callable returning one (user-supplied).

Slots: layout keys ``<family>_0 .. <family>_{K-1}`` of equal width form a slot family
(:func:`slot_families`): the vehicles (``neighbor_k`` in mazone's default observation,
``object_k`` in the ``highway_paper`` one) and e.g. the road markers (``marker_k``).

Per-object attribution (:func:`object_attributions`): the attribution of a vehicle slot is the sum
of its features' attributions; ``neighbor_ids`` maps the slot to the vehicle it held (-1 = empty).
:func:`aggregate_slots` sums each characteristic parameter of every slot family (e.g. the
longitudinal gap over all vehicle slots) into one feature, as the paper does for objects and road
markers before its statistics.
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
    "slot_families",
]

BASELINES: tuple[str, ...] = ("empty_road", "zeros")

_SLOT_KEY = re.compile(r"^(?P<family>[A-Za-z_]+?)_(?P<index>\d+)$")

VEHICLE_FAMILIES: tuple[str, ...] = ("neighbor", "object")
"""Slot families that hold other vehicles (in ``neighbor_ids`` order), by preference."""


def resolve_baseline(spec: str | Tensor | Callable[[], Tensor], obs_dim: int, venv: object | None = None) -> Tensor:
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
            raise ValueError(f"baseline must be one of {BASELINES}, a tensor or a callable, got {spec!r}")
    elif isinstance(spec, Tensor):
        value = spec
    elif callable(spec):
        value = spec()
    else:
        raise ValueError(f"baseline must be one of {BASELINES}, a tensor or a callable, got {type(spec).__name__}")
    value = torch.as_tensor(value, dtype=torch.float32).detach().cpu()
    if value.shape != (obs_dim,):
        raise ValueError(f"baseline must have shape [{obs_dim}], got {tuple(value.shape)}")
    if not torch.isfinite(value).all():
        raise ValueError("baseline must be finite")
    return value


def slot_families(observation_layout: Mapping[str, slice]) -> dict[str, list[slice]]:
    """Slot families of the layout: family -> slices of ``<family>_0 .. <family>_{K-1}``.

    Raises:
        ValueError: a family's indices are not 0..K-1 or its slots differ in width / are empty.

    """
    found: dict[str, dict[int, slice]] = {}
    for key, sl in observation_layout.items():
        m = _SLOT_KEY.match(key)
        if m:
            found.setdefault(m.group("family"), {})[int(m.group("index"))] = sl
    families: dict[str, list[slice]] = {}
    for family, by_index in found.items():
        if sorted(by_index) != list(range(len(by_index))):
            raise ValueError(f"observation_layout slots must be {family}_0..{family}_K-1, got {sorted(by_index)}")
        slots = [by_index[k] for k in range(len(by_index))]
        widths = {sl.stop - sl.start for sl in slots}
        if len(widths) > 1 or 0 in widths:
            raise ValueError(f"observation_layout {family} slots must have equal non-zero widths, got {sorted(widths)}")
        families[family] = slots
    return families


def neighbor_slots(observation_layout: Mapping[str, slice]) -> list[slice]:
    """The vehicle slots (``neighbor_k``, else ``object_k``) in slot order; [] if there are none."""
    families = slot_families(observation_layout)
    for family in VEHICLE_FAMILIES:
        if family in families:
            return families[family]
    return []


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
        raise ValueError(
            f"neighbor_ids must be [{attributions.shape[0]}, {len(slots)}], got {tuple(neighbor_ids.shape)}"
        )
    membership = torch.zeros(attributions.shape[1], len(slots), dtype=attributions.dtype, device=attributions.device)
    for k, sl in enumerate(slots):
        membership[sl, k] = 1.0
    ids = neighbor_ids.to(attributions.device)
    slot_attr = (attributions @ membership) * (ids >= 0)
    return slot_attr, ids


def aggregate_slots(
    values: np.ndarray, feature_names: Sequence[str], observation_layout: Mapping[str, slice]
) -> tuple[np.ndarray, list[str], list[list[int]]]:
    """Sum the j-th feature of every slot of a family into one column (other features unchanged).

    The aggregated column is named after slot 0's feature with ``<family>_0`` replaced by
    ``<family>s`` (e.g. ``neighbor_0_x`` -> ``neighbors_x``, ``marker_0_type`` ->
    ``markers_type``), or ``<family>s_<j>`` when the names do not carry the slot token. Columns
    keep the observation order (the aggregate sits where slot 0 was).

    Args:
        values: [N, F] per-feature values (e.g. normalized attributions).
        feature_names: F names.
        observation_layout: name -> slice (slot families as in :func:`slot_families`).

    Returns:
        ``(aggregated [N, F'], names [F'], members)``: ``members[j]`` lists the indices of the
        original features summed into column j.

    """
    if values.shape[1] != len(feature_names):
        raise ValueError(f"values has {values.shape[1]} columns but feature_names has {len(feature_names)}")
    owner: dict[int, tuple[str, int, list[slice]]] = {}  # feature -> (family, j, slots)
    for family, slots in slot_families(observation_layout).items():
        for sl in slots:
            for i in range(sl.start, sl.stop):
                owner[i] = (family, i - sl.start, slots)
    members: list[list[int]] = []
    names: list[str] = []
    for i, name in enumerate(feature_names):
        if i not in owner:
            members.append([i])
            names.append(name)
            continue
        family, j, slots = owner[i]
        if i != slots[0].start + j:
            continue  # summed into slot 0's column
        members.append([sl.start + j for sl in slots])
        merged = name.replace(f"{family}_0", f"{family}s")
        names.append(merged if merged != name else f"{family}s_{j}")
    columns = [values[:, m].sum(axis=1) for m in members]
    return np.stack(columns, axis=1), names, members
