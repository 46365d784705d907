"""Model checks from attributions: dead inputs, mis-normalized inputs, human-intuition expectations.

The highway paper (Pankiewicz & Kowalczyk 2022, section 5) found two real bugs by looking at
attributions: a broken concatenation that blocked the gradient of part of the input (*dead
inputs*), and a lateral position normalized to (-2, 0) instead of (-1, 1) (*mis-normalized
input*). The rules, all on normalized observations (declared range [-1, 1]):

- **dead input** (:func:`dead_inputs`): the feature differs from the baseline by more than
  ``value_tol`` on at least ``min_varying`` samples, yet its normalized attribution (share, see
  :func:`mazone.explain.stats.normalize_attributions`) stays below ``share_tol`` on *every* one of
  them. A blocked gradient gives exactly 0; an unimportant but connected feature still gets a
  share of order 1e-4 or more.
- **mis-normalized input** (:func:`misnormalized_inputs`), by signature:
  ``outside``: more than ``outside_frac`` of the samples lie outside [-1, 1] by more than
  ``range_tol`` (an unclipped wrong normalization, the paper's (-2, 0)).
  When the env reports raw values (``raw_observation()``, measured independently of the
  normalization): ``mismatch``: more than ``outside_frac`` of the samples differ by more than
  ``range_tol`` from the declared normalization ``clip(2 (raw - low) / (high - low) - 1, -1, 1)``
  of their raw value (a wrong normalization formula, even when clipped); ``raw_outside``: more
  than ``clipped_frac`` of the raw values fall outside the declared raw range (the range is
  declared too narrow and clipping hides the feature's values).
  Without raw values: ``pinned``: more than ``pinned_frac`` of the samples sit exactly on one
  bound while the others take more than 10 distinct values (a wrong normalization hidden by
  clipping piles a continuous quantity up at the clip). This heuristic also fires for a feature
  whose natural limit is its declared bound (the cosine of an aligned heading is exactly 1), so
  it is only used when the env reports no raw values.
  Binary flags are exempt from ``pinned``; neighbour-slot features are judged on occupied slots
  only (``neighbor_ids >= 0``).
- **expectations** (:class:`Expectation`, :data:`DEFAULT_EXPECTATIONS`): declarative statements
  over feature-name patterns (``fnmatch``) and action groups, each evaluated to pass / fail /
  skipped with its statistic (:func:`evaluate_expectations`).
"""

from __future__ import annotations

import fnmatch
import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Literal

import numpy as np
from scipy import stats

from mazone.explain.attribution import VEHICLE_FAMILIES, neighbor_slots, slot_families
from mazone.explain.stats import ALPHA, _num
from mazone.tomlfile import read_toml

__all__ = [
    "DEFAULT_EXPECTATIONS",
    "Expectation",
    "dead_inputs",
    "evaluate_expectations",
    "load_expectations",
    "misnormalized_inputs",
]


def dead_inputs(
    shares: np.ndarray,
    obs: np.ndarray,
    baseline: np.ndarray,
    feature_names: Sequence[str],
    value_tol: float = 1e-3,
    min_varying: int = 10,
    share_tol: float = 1e-5,
) -> list[dict[str, object]]:
    """Features whose attribution is ~0 on every sample although their value moves off the baseline.

    Args:
        shares: [N, F] normalized attributions.
        obs: [N, F] normalized observations.
        baseline: [F] the IG baseline (normalized units).
        feature_names: F names.
        value_tol: |obs - baseline| above which a sample counts as varying [normalized units].
        min_varying: varying samples needed before a feature can be judged.
        share_tol: largest share a dead feature may reach.

    Returns:
        One ``{feature, index, varying_samples, max_share, value_std}`` per dead feature.

    """
    moved = np.abs(obs - baseline[None, :]) > value_tol
    counts = moved.sum(axis=0)
    max_share = np.where(moved, shares, 0.0).max(axis=0) if len(obs) else np.zeros(len(baseline))
    std = obs.std(axis=0) if len(obs) else np.zeros(len(baseline))
    dead = np.flatnonzero((counts >= min_varying) & (max_share < share_tol))
    return [
        {
            "feature": feature_names[i],
            "index": int(i),
            "varying_samples": int(counts[i]),
            "max_share": float(max_share[i]),
            "value_std": float(std[i]),
        }
        for i in dead
    ]


def _occupied(obs: np.ndarray, layout: Mapping[str, slice] | None, neighbor_ids: np.ndarray | None) -> np.ndarray:
    """[N, F] mask of the entries that carry a measurement.

    Empty neighbour slots do not (``neighbor_ids < 0``), nor the slots of other families (e.g. the
    ``highway_paper`` set's ``marker_k``) whose first feature, the presence / type, sits at its
    documented "none" value -1: their other features are zeros by convention, not measurements.
    """
    valid = np.ones(obs.shape, dtype=bool)
    if layout is None:
        return valid
    vehicles = neighbor_slots(layout)
    if neighbor_ids is not None:
        for k, sl in enumerate(vehicles):
            valid[:, sl] = (neighbor_ids[:, k] >= 0)[:, None]
    for family, slots in slot_families(layout).items():
        if family in VEHICLE_FAMILIES:
            continue
        for sl in slots:
            valid[:, sl] = (obs[:, sl.start] > -1.0 + 1e-6)[:, None]
    return valid


def misnormalized_inputs(
    obs: np.ndarray,
    feature_names: Sequence[str],
    observation_layout: Mapping[str, slice] | None = None,
    neighbor_ids: np.ndarray | None = None,
    range_tol: float = 1e-3,
    outside_frac: float = 1e-3,
    pinned_frac: float = 0.2,
    clipped_frac: float = 0.05,
    raw: np.ndarray | None = None,
    feature_low: np.ndarray | None = None,
    feature_high: np.ndarray | None = None,
) -> tuple[list[dict[str, object]], list[dict[str, object]]]:
    """Features whose normalized values sit outside or piled at a bound of the range [-1, 1].

    Args:
        obs: [N, F] normalized observations.
        feature_names: F names.
        observation_layout: name -> slice (to judge neighbour slots on occupied rows only).
        neighbor_ids: [N, K] vehicle ids (-1 = empty slot).
        range_tol: how far outside [-1, 1] a value must be to count as outside.
        outside_frac: fraction of outside samples that flags a feature.
        pinned_frac: fraction of samples on one bound that flags a continuous feature (only
            without ``raw``).
        clipped_frac: fraction of raw values outside the declared raw range that flags a
            feature (only with ``raw``).
        raw: [N, F] raw values measured by the env (enables ``mismatch``).
        feature_low: [F] declared raw lower bounds (with ``raw``).
        feature_high: [F] declared raw upper bounds (with ``raw``).

    Returns:
        ``(findings, ranges)``: one ``{feature, index, kind, fraction, min, max, q01, q99}`` per
        flagged feature and signature, and the observed range summary of every feature.

    """
    valid = _occupied(obs, observation_layout, neighbor_ids)
    expected = raw_pos = None
    if raw is not None:
        if feature_low is None or feature_high is None:
            raise ValueError("raw needs feature_low and feature_high")
        low, high = np.asarray(feature_low, float), np.asarray(feature_high, float)
        raw_pos = 2.0 * (raw - low) / (high - low) - 1.0  # declared normalization, unclipped
        expected = np.clip(raw_pos, -1.0, 1.0)
    findings: list[dict[str, object]] = []
    ranges: list[dict[str, object]] = []
    for i, name in enumerate(feature_names):
        v = obs[valid[:, i], i]
        if v.size == 0:
            ranges.append({"feature": name, "samples": 0})
            continue
        q01, q99 = np.quantile(v, [0.01, 0.99])
        summary = {
            "feature": name,
            "samples": int(v.size),
            "min": float(v.min()),
            "max": float(v.max()),
            "q01": float(q01),
            "q99": float(q99),
            "mean": float(v.mean()),
        }
        outside = float(np.mean(np.abs(v) > 1.0 + range_tol))
        at_low = np.isclose(v, -1.0, rtol=0, atol=1e-6)
        at_high = np.isclose(v, 1.0, rtol=0, atol=1e-6)
        inner = v[~(at_low | at_high)]
        pinned = max(float(at_low.mean()), float(at_high.mean()))
        summary.update({"outside_fraction": outside, "pinned_fraction": pinned})
        ranges.append(summary)
        if outside > outside_frac:
            findings.append({**summary, "index": i, "kind": "outside", "fraction": outside})
        if expected is None:
            if pinned > pinned_frac and np.unique(inner).size > 10:
                findings.append({**summary, "index": i, "kind": "pinned", "fraction": pinned})
            continue
        off = float(np.mean(np.abs(v - expected[valid[:, i], i]) > range_tol))
        clipped = float(np.mean(np.abs(raw_pos[valid[:, i], i]) > 1.0 + range_tol))
        summary.update({"mismatch_fraction": off, "raw_outside_fraction": clipped})
        if off > outside_frac:
            findings.append({**summary, "index": i, "kind": "mismatch", "fraction": off})
        if clipped > clipped_frac:
            findings.append({**summary, "index": i, "kind": "raw_outside", "fraction": clipped})
    return findings, ranges


@dataclass(frozen=True)
class Expectation:
    """One human-intuition expectation about where the policy's attention goes.

    Attributes:
        name: short identifier.
        description: the statement in words.
        kind: ``"group_greater"``: the summed share of ``features`` is larger in ``groups`` than in
            ``versus`` (one-sided Welch t-test, ``p < alpha``); ``"correlation"``: the summed
            share of ``features`` correlates with the raw value of ``value`` with sign ``sign``
            (Spearman, ``p < alpha`` and ``|rho| >= min_abs``), on the samples of ``groups``
            (all samples if empty).
        features: ``fnmatch`` patterns over the feature names (per-slot names such as
            ``neighbor_0_*`` and slot aggregates such as ``neighbors_x`` both match).
        groups: action groups the statement is about; absent groups are ignored, and the
            expectation is skipped if none is present (``group_greater``).
        versus: the compared groups (empty: every other group).
        value: feature name whose raw value the share should follow (``correlation``), or a
            tuple of alternative names (the first one the env has is used).
        sign: expected sign of the correlation (+1 or -1).
        min_abs: smallest |rho| that passes.

    """

    name: str
    description: str
    kind: Literal["group_greater", "correlation"]
    features: tuple[str, ...]
    groups: tuple[str, ...] = ()
    versus: tuple[str, ...] = ()
    value: str | tuple[str, ...] = ()
    sign: int = 1
    min_abs: float = 0.0


_SPEED = ("ego_speed", "ego_vel_s")
_POSITIONS = ("neighbors_x", "neighbors_y", "objects_pos_s", "objects_pos_d")
_BRAKING = ("brake", "SLOWER")


def _more_while(name: str, description: str, features: tuple[str, ...], groups: tuple[str, ...]) -> Expectation:
    """A ``group_greater`` row of the default table (versus every other group)."""
    return Expectation(name=name, description=description, kind="group_greater", features=features, groups=groups)


def _grows_with_speed(name: str, description: str, features: tuple[str, ...]) -> Expectation:
    """A ``correlation`` row of the default table: the share grows with the ego speed."""
    return Expectation(name=name, description=description, kind="correlation", features=features, value=_SPEED, sign=1)


DEFAULT_EXPECTATIONS: tuple[Expectation, ...] = (
    _more_while(
        "nearest_car_while_braking",
        "the nearest car (vehicle slot 0) matters more while braking",
        ("neighbor_0_*", "object_0_*"),
        _BRAKING,
    ),
    _grows_with_speed(
        "speed_limit_with_speed",
        "the speed-limit feature matters more as speed grows",
        ("ego_speed_limit", "ego_vel_s_limit_exec"),
    ),
    _grows_with_speed(
        "neighbor_positions_with_speed",
        "the other cars' positions matter more as speed grows (the gap must grow with speed)",
        _POSITIONS,
    ),
    _more_while(
        "neighbor_positions_while_braking",
        "the other cars' positions matter more while braking (the paper's Fig. 5)",
        _POSITIONS,
        _BRAKING,
    ),
    _grows_with_speed(
        "accel_with_speed",
        "the faster the car drives, the more it attends to its acceleration",
        ("ego_accel", "ego_acc_s"),
    ),
    _more_while(
        "lateral_position_in_lane_changes",
        "the lateral position matters more in lane changes (the paper's Fig. 3)",
        ("ego_lateral", "ego_pos_d"),
        (
            "LANE_LEFT",
            "LANE_RIGHT",
            "lane_change_left",
            "lane_change_right",
            "prepare_lane_change_left",
            "prepare_lane_change_right",
        ),
    ),
)
"""The default table, written for mazone's observation names (the ``default`` set of
``core/observation.py`` and the ``highway_paper`` set) and its action groups: the continuous bands
of :func:`mazone.explain.collect.continuous_groups` (``brake`` / ``cruise`` / ``accelerate``),
the ``meta`` action names and the ``maneuver`` names. An entry whose features or groups the env
lacks is reported as skipped."""


_KINDS = ("group_greater", "correlation")


def load_expectations(path: str | os.PathLike) -> tuple[Expectation, ...]:
    """Read an expectations table from TOML: one ``[[expectation]]`` table per entry.

    Keys are the :class:`Expectation` fields; lists become tuples. Example::

        [[expectation]]
        name = "front_car_while_braking"
        description = "the nearest car matters more while braking"
        kind = "group_greater"
        features = ["neighbor_0_*"]
        groups = ["brake"]

    Raises:
        ValueError: a missing file, an unknown or missing key, or a bad ``kind`` / ``sign``.

    """
    data = read_toml(path, "expectations file")
    entries = data.get("expectation")
    if not isinstance(entries, list) or not entries:
        raise ValueError(f"{str(path)!r} must hold one or more [[expectation]] tables")
    known = {f.name for f in fields(Expectation)}
    out = []
    for i, entry in enumerate(entries):
        unknown = sorted(set(entry) - known)
        if unknown:
            raise ValueError(f"expectation {i}: unknown key(s) {unknown}; valid keys: {sorted(known)}")
        missing = sorted({"name", "description", "kind", "features"} - set(entry))
        if missing:
            raise ValueError(f"expectation {i}: missing key(s) {missing}")
        if entry["kind"] not in _KINDS:
            raise ValueError(f"expectation {entry['name']!r}: kind must be one of {_KINDS}, got {entry['kind']!r}")
        if entry.get("sign", 1) not in (1, -1):
            raise ValueError(f"expectation {entry['name']!r}: sign must be 1 or -1")
        if entry["kind"] == "correlation" and not entry.get("value"):
            raise ValueError(f"expectation {entry['name']!r}: a correlation needs 'value'")
        out.append(Expectation(**{k: tuple(v) if isinstance(v, list) else v for k, v in entry.items()}))
    return tuple(out)


def _match(patterns: Sequence[str], names: Sequence[str]) -> list[int]:
    return [i for i, n in enumerate(names) if any(fnmatch.fnmatchcase(n, p) for p in patterns)]


def evaluate_expectations(
    expectations: Sequence[Expectation],
    shares: Mapping[str, np.ndarray],
    values: Mapping[str, np.ndarray],
    groups: np.ndarray,
    group_names: Sequence[str],
    alpha: float = ALPHA,
) -> list[dict[str, object]]:
    """Evaluate each expectation to ``passed`` True / False, or ``status == "skipped"``.

    Args:
        expectations: the table.
        shares: feature name -> [N] normalized attribution (per-slot and aggregated names).
        values: feature name -> [N] raw feature value.
        groups: [N] group index of each sample.
        group_names: names of the groups.
        alpha: significance level.

    Returns:
        One dict per expectation: its fields, ``status`` (``"pass"``, ``"fail"``, ``"skipped"``),
        ``passed`` (bool or None), ``statistic`` / ``p`` and the matched ``matched_features``.

    """
    names = list(shares)
    out: list[dict[str, object]] = []
    for e in expectations:
        row: dict[str, object] = {
            **asdict(e),
            "status": "skipped",
            "passed": None,
            "statistic": None,
            "p": None,
            "reason": "",
        }
        idx = _match(e.features, names)
        row["matched_features"] = [names[i] for i in idx]
        if not idx:
            row["reason"] = f"no feature matches {list(e.features)}"
            out.append(row)
            continue
        share = np.sum([shares[names[i]] for i in idx], axis=0)
        present = [g for g, n in enumerate(group_names) if n in e.groups and np.any(groups == g)]
        if e.kind == "group_greater":
            others = [g for g, n in enumerate(group_names) if g not in present and (not e.versus or n in e.versus)]
            a = share[np.isin(groups, present)]
            b = share[np.isin(groups, others)]
            if len(a) < 2 or len(b) < 2:
                row["reason"] = f"needs >= 2 samples in {list(e.groups)} and in the other groups"
                out.append(row)
                continue
            res = stats.ttest_ind(a, b, equal_var=False, alternative="greater")
            row.update(
                {
                    "statistic": _num(res.statistic),
                    "p": _num(res.pvalue),
                    "mean_in_groups": float(a.mean()),
                    "mean_elsewhere": float(b.mean()),
                }
            )
            ok = bool(np.isfinite(res.pvalue) and res.pvalue < alpha)
            if not np.isfinite(res.pvalue):  # both sides constant: no variance to test against
                row["reason"] = "the share is constant in both sets of samples (no t statistic)"
        elif e.kind == "correlation":
            candidates = (e.value,) if isinstance(e.value, str) else tuple(e.value)
            value = next((v for v in candidates if v in values), None)
            if value is None:
                row["reason"] = f"no feature named {list(candidates)}"
                out.append(row)
                continue
            row["value_feature"] = value
            rows = np.isin(groups, present) if e.groups else np.ones(len(share), dtype=bool)
            x, y = share[rows], values[value][rows]
            if len(x) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
                row["reason"] = "the share or the value is constant on these samples"
                out.append(row)
                continue
            res = stats.spearmanr(x, y)
            rho, p = float(res.statistic), float(res.pvalue)
            row.update({"statistic": _num(rho), "p": _num(p)})
            ok = bool(np.isfinite(p) and p < alpha and np.sign(rho) == np.sign(e.sign) and abs(rho) >= e.min_abs)
        else:
            raise ValueError(f"expectation {e.name!r}: kind must be one of {_KINDS}, got {e.kind!r}")
        row.update({"status": "pass" if ok else "fail", "passed": ok})
        out.append(row)
    return out
