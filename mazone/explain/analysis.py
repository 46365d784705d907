"""Run the full attribution analysis of a :class:`~mazone.explain.collect.Samples` set.

:func:`analyze` returns the content of ``stats.json`` (JSON-safe: NaN becomes ``null``):

- ``summary``: sample count, explained output, baseline, IG steps, convergence delta, group sizes.
- ``features``: the analysis features with their mean share. Slot families are summed per
  characteristic parameter (``neighbors_x`` = sum over slots of ``neighbor_k_x``; ``objects_*``,
  ``markers_*`` likewise), as the paper sums objects and road markers; every other feature is its
  own analysis feature.
- ``t_tests`` (per action group, and ``"all"``: the overall distribution, as the paper tests
  its continuous agent), ``welch_anova`` (features significant in some t-test), ``games_howell``
  (features with a significant Welch ANOVA): :mod:`mazone.explain.stats` on the shares.
- ``pearson`` / ``spearman``: ``attribution_vs_feature``: share of every analysis feature against
  the raw value of every feature outside the slots (the ego's; the paper's Tables 4, 5), per action group and over
  all samples (``"all"``); ``attribution_vs_output``: share against every policy output (action
  probabilities, or action means) over all samples. Each as ``{rows, cols, groups: {g: {r, p}}}``.
- ``mutual_information``: MI [nats] of the action (the group label for discrete policies, the
  explained action mean for continuous ones) with every raw feature value and every analysis
  feature's share (the paper's Table 3), sorted high to low.
- ``objects``: per neighbour slot (slot 0 = nearest), how often it holds a car and the mean share
  of its features when it does (which cars the policy attends to).
- ``dead_inputs``, ``misnormalized_inputs``, ``observed_ranges``, ``expectations``:
  :mod:`mazone.explain.checks`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mazone.explain.attribution import aggregate_slots, neighbor_slots, slot_families
from mazone.explain.checks import (
    DEFAULT_EXPECTATIONS,
    Expectation,
    dead_inputs,
    evaluate_expectations,
    misnormalized_inputs,
)
from mazone.explain.collect import Samples
from mazone.explain.ig import DELTA_ATOL, DELTA_RTOL
from mazone.explain.stats import (
    ALPHA,
    MU0,
    correlations,
    games_howell,
    mutual_information,
    normalize_attributions,
    one_sided_t_tests,
    welch_anova,
)

__all__ = ["analysis_features", "analyze", "value_features"]


def analysis_features(samples: Samples) -> tuple[np.ndarray, list[str], list[list[int]]]:
    """Shares of the analysis features [N, F'] (neighbour slots summed), names and members."""
    shares = normalize_attributions(samples.attributions)
    return aggregate_slots(shares, samples.feature_names, samples.observation_layout)


def value_features(samples: Samples) -> list[int]:
    """Indices of the features whose raw values the correlations use (those outside slots)."""
    in_slot = np.zeros(len(samples.feature_names), dtype=bool)
    for slots in slot_families(samples.observation_layout).values():
        for sl in slots:
            in_slot[sl] = True
    return [i for i in range(len(samples.feature_names)) if not in_slot[i]]


def _nan_to_none(a: np.ndarray) -> list:
    return [[None if not np.isfinite(v) else float(v) for v in row] for row in np.asarray(a)]


def _correlation_block(
    x: np.ndarray,
    y: np.ndarray,
    rows: list[str],
    cols: list[str],
    groups: np.ndarray,
    group_names: Sequence[str],
    method: str,
    per_group: bool,
) -> dict[str, object]:
    blocks: dict[str, object] = {}
    subsets = [("all", np.ones(len(x), dtype=bool))]
    if per_group:
        subsets += [(name, groups == g) for g, name in enumerate(group_names)]
    for name, sel in subsets:
        r, p = correlations(x[sel], y[sel], method)
        blocks[name] = {"n": int(sel.sum()), "r": _nan_to_none(r), "p": _nan_to_none(p)}
    return {"rows": rows, "cols": cols, "groups": blocks}


def analyze(
    samples: Samples,
    expectations: Sequence[Expectation] = DEFAULT_EXPECTATIONS,
    mu0: float = MU0,
    alpha: float = ALPHA,
    seed: int = 0,
) -> dict[str, object]:
    """The statistics and model checks of ``samples`` (the ``stats.json`` content, see module)."""
    if len(samples) < 3:
        raise ValueError(f"samples must hold at least 3 samples, got {len(samples)}")
    shares, names, members = analysis_features(samples)
    full_shares = normalize_attributions(samples.attributions)
    groups, group_names = samples.groups, list(samples.group_names)

    t_tests = one_sided_t_tests(shares, np.zeros(len(samples), dtype=np.int64), ["all"], names, mu0=mu0, alpha=alpha)
    t_tests.update(one_sided_t_tests(shares, groups, group_names, names, mu0=mu0, alpha=alpha))
    significant = [f for f in names if any(t_tests[g][f]["significant"] for g in t_tests)]
    anova = welch_anova(shares, groups, group_names, names, significant, alpha=alpha)
    post_hoc = games_howell(
        shares, groups, group_names, names, [f for f in significant if anova[f]["significant"]], alpha=alpha
    )

    vidx = value_features(samples)
    vnames = [samples.feature_names[i] for i in vidx]
    values = samples.raw[:, vidx]
    corr: dict[str, dict[str, object]] = {}
    for method in ("pearson", "spearman"):
        corr[method] = {
            "attribution_vs_feature": _correlation_block(
                shares, values, names, vnames, groups, group_names, method, per_group=True
            ),
            "attribution_vs_output": _correlation_block(
                shares, samples.outputs, names, list(samples.output_names), groups, group_names, method, per_group=False
            ),
        }

    action = groups if samples.discrete else samples.target_value
    k_mi = min(3, len(samples) - 1)  # scikit-learn's 3 neighbours; fewer for a handful of samples
    mi_values = mutual_information(action, samples.raw, discrete=samples.discrete, k=k_mi, seed=seed)
    mi_attr = mutual_information(action, shares, discrete=samples.discrete, k=k_mi, seed=seed + 1)
    mi_rows = [
        {"name": n, "kind": "feature", "mi": float(v)} for n, v in zip(samples.feature_names, mi_values, strict=True)
    ] + [{"name": f"attr_{n}", "kind": "attribution", "mi": float(v)} for n, v in zip(names, mi_attr, strict=True)]
    mi_rows.sort(key=lambda r: -r["mi"])

    dead = dead_inputs(full_shares, samples.obs, samples.baseline, samples.feature_names)
    misnorm, ranges = misnormalized_inputs(
        samples.obs,
        samples.feature_names,
        samples.observation_layout,
        samples.neighbor_ids,
        raw=samples.raw if samples.raw_from_env else None,
        feature_low=samples.feature_low,
        feature_high=samples.feature_high,
    )
    share_map = {n: full_shares[:, i] for i, n in enumerate(samples.feature_names)}
    share_map.update({n: shares[:, i] for i, n in enumerate(names)})
    value_map = {n: samples.raw[:, i] for i, n in enumerate(samples.feature_names)}
    checks = evaluate_expectations(expectations, share_map, value_map, groups, group_names, alpha=alpha)

    objects = []
    for k, sl in enumerate(neighbor_slots(samples.observation_layout)):
        occupied = samples.neighbor_ids[:, k] >= 0
        slot_share = full_shares[:, sl].sum(axis=1)
        objects.append(
            {
                "slot": f"neighbor_{k}",
                "occupied_fraction": float(occupied.mean()),
                "mean_share_when_occupied": float(slot_share[occupied].mean()) if occupied.any() else None,
            }
        )
    abs_delta = np.abs(samples.delta)
    converged = abs_delta <= DELTA_RTOL * np.abs(samples.attributions).sum(-1) + DELTA_ATOL
    ig_steps = samples.ig_steps if samples.ig_steps is not None else np.full(len(samples), samples.steps)
    return {
        "summary": {
            "samples": len(samples),
            "action_type": samples.action_type,
            "explained": samples.explained,
            "baseline": samples.baseline_name,
            "ig_steps": samples.steps,
            "ig_max_steps": samples.max_steps if samples.max_steps is not None else samples.steps,
            "ig_refined_fraction": float(np.mean(ig_steps > samples.steps)),
            "ig_converged_fraction": float(np.mean(converged)),
            "ig_tolerance": f"|delta| <= {DELTA_RTOL:g} * sum |attribution| + {DELTA_ATOL:g}",
            "ig_precision": samples.precision,
            "normalization": "share_f = |a_f| / sum_g |a_g| per sample (shares sum to 1)",
            "mu0": mu0,
            "alpha": alpha,
            "delta_abs_max": float(abs_delta.max()),
            "delta_abs_mean": float(abs_delta.mean()),
            "target_abs_mean": float(np.abs(samples.target_value).mean()),
            "groups": {n: int((groups == g).sum()) for g, n in enumerate(group_names)},
            **samples.meta,
        },
        "features": [
            {
                "name": n,
                "members": [samples.feature_names[m] for m in members[i]],
                "mean_share": float(shares[:, i].mean()),
                "std_share": float(shares[:, i].std()),
                "significant_in": [g for g in t_tests if t_tests[g][n]["significant"]],
            }
            for i, n in enumerate(names)
        ],
        "feature_names": list(samples.feature_names),
        "objects": objects,
        "dead_inputs": dead,
        "misnormalized_inputs": misnorm,
        "observed_ranges": ranges,
        "t_tests": t_tests,
        "welch_anova": anova,
        "games_howell": post_hoc,
        "pearson": corr["pearson"],
        "spearman": corr["spearman"],
        "mutual_information": mi_rows,
        "expectations": checks,
    }
