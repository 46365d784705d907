"""The highway paper's attribution statistics (Pankiewicz & Kowalczyk 2022, section 4.5).

**Normalized attribution** (what the tests and correlations use, "attention"): per sample,

    share_f = |a_f| / sum_g |a_g|

so the shares of a sample are >= 0 and sum to 1 (a sample whose attributions are all 0 gets all
shares 0). The paper's threshold ``mu0 = 0.03`` thus reads "the feature gets more than 3 % of the
decision's attribution on average".

Per feature and action group (a maneuver for discrete policies, an acceleration band for
continuous ones):

- :func:`one_sided_t_tests`: ``H0: mu = mu0`` vs ``H1: mu > mu0`` (``scipy.stats.ttest_1samp``,
  ``alternative="greater"``) at ``alpha``, with mean, std and the two-sided 95 % CI of the mean.
- :func:`welch_anova`: Welch's ANOVA across the groups (``scipy.stats.f_oneway(...,
  equal_var=False)``) for the features significant in at least one group.
- :func:`games_howell`: the Games-Howell post-hoc pairs (``scipy.stats.tukey_hsd(...,
  equal_var=False)``) for the features whose Welch ANOVA is significant.
- :func:`correlations`: Pearson and Spearman coefficients with two-sided p-values, vectorized
  over column pairs (the same values as ``scipy.stats.pearsonr`` / ``spearmanr``), and
  :func:`strength` bands: ``|r| < 0.4`` weak, ``0.4 <= |r| <= 0.8`` moderate, ``> 0.8`` strong.
- :func:`mutual_information`: MI [nats] between the action and a feature (value or attribution).
  k-nearest-neighbour estimators, as scikit-learn's ``mutual_info_regression/classif`` (not a
  dependency): Kraskov-Stoegbauer-Grassberger (2004, estimator 1) for a continuous action, Ross
  (2014) for a discrete one; ``k = 3`` neighbours, both variables scaled to unit variance, ties
  broken by 1e-10-scale seeded noise, negative estimates clipped to 0.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import special, stats
from scipy.spatial import cKDTree

__all__ = [
    "ALPHA",
    "MU0",
    "correlations",
    "games_howell",
    "mutual_information",
    "normalize_attributions",
    "one_sided_t_tests",
    "strength",
    "welch_anova",
]

ALPHA = 0.05
"""Significance level of every test (the paper's alpha)."""

MU0 = 0.03
"""Null-hypothesis mean of the normalized attribution (the paper's ``H0: mu = 0.03``)."""

WEAK, STRONG = 0.4, 0.8
"""Correlation strength bands: ``|r| < WEAK`` weak, ``|r| > STRONG`` strong, else moderate."""


def normalize_attributions(attributions: np.ndarray) -> np.ndarray:
    """Shares ``|a_f| / sum_g |a_g|`` per sample [N, F] (rows of zeros stay zeros)."""
    a = np.abs(np.asarray(attributions, dtype=np.float64))
    if a.ndim != 2:
        raise ValueError(f"attributions must be [N, F], got shape {a.shape}")
    total = a.sum(axis=1, keepdims=True)
    return np.divide(a, total, out=np.zeros_like(a), where=total > 0)


def _group_rows(groups: np.ndarray, num_groups: int) -> list[np.ndarray]:
    groups = np.asarray(groups)
    if groups.ndim != 1:
        raise ValueError(f"groups must be [N] integer labels, got shape {groups.shape}")
    if groups.size and (groups.min() < 0 or groups.max() >= num_groups):
        raise ValueError(f"groups must be in [0, {num_groups}), got [{groups.min()}, {groups.max()}]")
    return [np.flatnonzero(groups == g) for g in range(num_groups)]


def one_sided_t_tests(
    shares: np.ndarray,
    groups: np.ndarray,
    group_names: Sequence[str],
    feature_names: Sequence[str],
    mu0: float = MU0,
    alpha: float = ALPHA,
) -> dict[str, dict[str, dict[str, float | int | bool | None]]]:
    """``H0: mu = mu0`` vs ``H1: mu > mu0`` per group and feature.

    Args:
        shares: [N, F] normalized attributions.
        groups: [N] group index of each sample (into ``group_names``).
        group_names: names of the groups.
        feature_names: F names.
        mu0: null-hypothesis mean.
        alpha: significance level.

    Returns:
        ``{group: {feature: {n, mean, std, ci_low, ci_high, t, p, significant}}}``; groups with
        fewer than 2 samples get ``t = p = None`` and ``significant = False``.

    """
    _check_columns(shares, feature_names, "shares")
    out: dict[str, dict[str, dict[str, float | int | bool | None]]] = {}
    for name, rows in zip(group_names, _group_rows(groups, len(group_names)), strict=True):
        x = shares[rows]
        n = len(rows)
        mean = x.mean(axis=0) if n else np.full(x.shape[1], np.nan)
        if n >= 2:
            std = x.std(axis=0, ddof=1)
            half = stats.t.ppf(0.975, n - 1) * std / np.sqrt(n)
            with np.errstate(invalid="ignore", divide="ignore"):
                res = stats.ttest_1samp(x, mu0, axis=0, alternative="greater")
            t_stat, p = res.statistic, res.pvalue
        else:
            std = half = t_stat = p = np.full(x.shape[1], np.nan)
        out[name] = {
            f: {
                "n": n,
                "mean": _num(mean[i]),
                "std": _num(std[i]),
                "ci_low": _num(mean[i] - half[i]),
                "ci_high": _num(mean[i] + half[i]),
                "t": _num(t_stat[i]),
                "p": _num(p[i]),
                "significant": bool(np.isfinite(p[i]) and p[i] < alpha),
            }
            for i, f in enumerate(feature_names)
        }
    return out


def _testable_samples(
    shares: np.ndarray, groups: np.ndarray, n_groups: int, feature_names: Sequence[str], features: Sequence[str]
) -> tuple[list[int], dict[str, list[np.ndarray]]]:
    """The arguments of :func:`welch_anova` and :func:`games_howell` checked and split: the
    groups with >= 2 samples, and each feature's samples in those groups."""
    _check_columns(shares, feature_names, "shares")
    rows = _group_rows(groups, n_groups)
    usable = [g for g, r in enumerate(rows) if len(r) >= 2]
    index = {f: i for i, f in enumerate(feature_names)}
    return usable, {f: [shares[:, index[f]][rows[g]] for g in usable] for f in features}


def welch_anova(
    shares: np.ndarray,
    groups: np.ndarray,
    group_names: Sequence[str],
    feature_names: Sequence[str],
    features: Sequence[str],
    alpha: float = ALPHA,
) -> dict[str, dict[str, object]]:
    """Welch's ANOVA of each feature in ``features`` across the groups with >= 2 samples.

    Returns:
        ``{feature: {F, p, significant, groups}}`` (``F = p = None`` when fewer than 2 groups
        can be tested or every group is constant). A constant group among varying ones (a
        share that is exactly 0 in one action group, say) has an infinite Welch weight: its
        variance is taken as ``1e-12`` of the largest group variance (the limit, in which any
        difference of its mean is significant), see :func:`_welch_f`.

    """
    usable, samples = _testable_samples(shares, groups, len(group_names), feature_names, features)
    out: dict[str, dict[str, object]] = {}
    for f, per_group in samples.items():
        stat = p = float("nan")
        if len(usable) >= 2:
            stat, p = _welch_f(per_group)
        out[f] = {
            "F": _num(stat),
            "p": _num(p),
            "significant": bool(np.isfinite(p) and p < alpha),
            "groups": [group_names[g] for g in usable],
        }
    return out


WELCH_VARIANCE_FLOOR = 1e-12
"""A constant group's variance in Welch's ANOVA, relative to the largest group variance."""


def _welch_f(samples: list[np.ndarray]) -> tuple[float, float]:
    """Welch's ANOVA ``(F, p)`` of ``samples`` (each with >= 2 values): scipy's
    ``f_oneway(equal_var=False)`` when every group varies; otherwise Welch's formula with the
    constant groups' variances at :data:`WELCH_VARIANCE_FLOOR` of the largest (NaN, NaN when
    every group is constant)."""
    # a group of equal values is constant (its float variance can come out ~1e-34, not 0)
    var = np.array([np.var(x, ddof=1) if np.ptp(x) > 0 else 0.0 for x in samples])
    if not np.any(var > 0):
        return float("nan"), float("nan")
    if np.all(var > 0):
        with np.errstate(invalid="ignore", divide="ignore"):
            res = stats.f_oneway(*samples, equal_var=False)
        return float(res.statistic), float(res.pvalue)
    k = len(samples)
    n = np.array([len(x) for x in samples], dtype=np.float64)
    mean = np.array([np.mean(x) for x in samples])
    var = np.maximum(var, WELCH_VARIANCE_FLOOR * var.max())
    w = n / var
    grand = np.sum(w * mean) / np.sum(w)
    a = np.sum(w * (mean - grand) ** 2) / (k - 1)
    tmp = np.sum((1 - w / np.sum(w)) ** 2 / (n - 1))
    f_stat = a / (1 + 2 * (k - 2) / (k * k - 1) * tmp)
    df2 = (k * k - 1) / (3 * tmp)
    return float(f_stat), float(stats.f.sf(f_stat, k - 1, df2))


def games_howell(
    shares: np.ndarray,
    groups: np.ndarray,
    group_names: Sequence[str],
    feature_names: Sequence[str],
    features: Sequence[str],
    alpha: float = ALPHA,
) -> dict[str, list[dict[str, object]]]:
    """Games-Howell pairwise comparisons of the group means of each feature in ``features``.

    Returns:
        ``{feature: [{a, b, mean_diff (a - b), p, significant}, ...]}`` over the pairs of groups
        with >= 2 samples. (scipy's family-wise CI of the pairs is not computed: its
        studentized-range quantiles cost seconds per feature; the group means carry 95 % CIs in
        :func:`one_sided_t_tests`.)

    """
    usable, samples = _testable_samples(shares, groups, len(group_names), feature_names, features)
    out: dict[str, list[dict[str, object]]] = {}
    for f, per_group in samples.items():
        pairs: list[dict[str, object]] = []
        if len(usable) >= 2:
            with np.errstate(invalid="ignore", divide="ignore"):
                res = stats.tukey_hsd(*per_group, equal_var=False)
            for i in range(len(usable)):
                for j in range(i + 1, len(usable)):
                    p = float(res.pvalue[i, j])
                    pairs.append(
                        {
                            "a": group_names[usable[i]],
                            "b": group_names[usable[j]],
                            "mean_diff": _num(res.statistic[i, j]),
                            "p": _num(p),
                            "significant": bool(np.isfinite(p) and p < alpha),
                        }
                    )
        out[f] = pairs
    return out


def correlations(x: np.ndarray, y: np.ndarray, method: str = "pearson") -> tuple[np.ndarray, np.ndarray]:
    """Correlation of every column of ``x`` [N, P] with every column of ``y`` [N, Q].

    Args:
        x: [N, P] samples.
        y: [N, Q] samples.
        method: ``"pearson"`` (linear) or ``"spearman"`` (rank, ties averaged).

    Returns:
        ``(r [P, Q], p [P, Q])`` with two-sided p-values (t distribution with N - 2 degrees of
        freedom, as scipy); NaN where a column is constant or N < 3.

    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.ndim != 2 or y.ndim != 2 or x.shape[0] != y.shape[0]:
        raise ValueError(f"x and y must be [N, P] and [N, Q], got {x.shape} and {y.shape}")
    if method == "spearman":
        x = stats.rankdata(x, axis=0)
        y = stats.rankdata(y, axis=0)
    elif method != "pearson":
        raise ValueError(f"method must be 'pearson' or 'spearman', got {method!r}")
    n = x.shape[0]
    if n < 3:
        nan = np.full((x.shape[1], y.shape[1]), np.nan)
        return nan, nan.copy()
    xc = x - x.mean(axis=0)
    yc = y - y.mean(axis=0)
    xn = np.linalg.norm(xc, axis=0)
    yn = np.linalg.norm(yc, axis=0)
    # a column that is constant up to rounding has no correlation
    x_const = xn <= 1e-12 * np.maximum(1.0, np.abs(x).max(axis=0)) * np.sqrt(n)
    y_const = yn <= 1e-12 * np.maximum(1.0, np.abs(y).max(axis=0)) * np.sqrt(n)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = (xc.T @ yc) / np.outer(xn, yn)
    r = np.clip(r, -1.0, 1.0)
    r[x_const, :] = np.nan
    r[:, y_const] = np.nan
    with np.errstate(invalid="ignore", divide="ignore"):
        t = r * np.sqrt((n - 2) / ((1.0 - r) * (1.0 + r)))
    p = 2.0 * special.stdtr(n - 2, -np.abs(t))
    return r, p


def strength(r: float | None) -> str | None:
    """The paper's strength band of a coefficient: ``"weak"``, ``"moderate"`` or ``"strong"``."""
    if r is None or not np.isfinite(r):
        return None
    a = abs(r)
    return "weak" if a < WEAK else ("strong" if a > STRONG else "moderate")


def _scaled(v: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    std = v.std()
    v = v / std if std > 0 else v - v.mean()
    return v + 1e-10 * max(1.0, float(np.abs(v).mean())) * rng.standard_normal(v.shape)


def _count_within(v: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Number of entries j of ``v`` [N] with ``|v_j - v_i| <= radius_i`` (self included).

    The distances are compared as computed (a tree query), not as ``v_i +- radius_i``, whose
    rounding would defeat the ``nextafter`` that makes the k-th neighbour's radius strict.
    """
    pts = v[:, None]
    return np.asarray(cKDTree(pts).query_ball_point(pts, radius, p=np.inf, return_length=True))


def _mi_continuous(x: np.ndarray, y: np.ndarray, k: int) -> float:
    n = x.shape[0]
    xy = np.stack([x, y], axis=1)
    eps = cKDTree(xy).query(xy, k=k + 1, p=np.inf)[0][:, -1]
    radius = np.nextafter(eps, 0)
    nx = _count_within(x, radius) - 1
    ny = _count_within(y, radius) - 1
    mi = special.digamma(n) + special.digamma(k) - np.mean(special.digamma(nx + 1)) - np.mean(special.digamma(ny + 1))
    return max(0.0, float(mi))


def _mi_discrete(labels: np.ndarray, c: np.ndarray, k: int) -> float:
    n = labels.shape[0]
    radius = np.zeros(n)
    label_counts = np.zeros(n)
    k_all = np.zeros(n)
    for label in np.unique(labels):
        mask = labels == label
        count = int(mask.sum())
        if count > 1:
            kk = min(k, count - 1)
            pts = c[mask][:, None]
            radius[mask] = np.nextafter(cKDTree(pts).query(pts, k=kk + 1)[0][:, -1], 0)
            k_all[mask] = kk
        label_counts[mask] = count
    keep = label_counts > 1
    if keep.sum() < 2:
        return 0.0
    c, radius = c[keep], radius[keep]
    m_all = _count_within(c, radius)
    mi = (
        special.digamma(int(keep.sum()))
        + np.mean(special.digamma(k_all[keep]))
        - np.mean(special.digamma(label_counts[keep]))
        - np.mean(special.digamma(m_all))
    )
    return max(0.0, float(mi))


def mutual_information(action: np.ndarray, values: np.ndarray, discrete: bool, k: int = 3, seed: int = 0) -> np.ndarray:
    """k-NN estimate of ``I(action; values[:, j])`` [nats] for each column j.

    Args:
        action: [N] the action (integer labels if ``discrete``, else a continuous value).
        values: [N, P] feature values or attributions.
        discrete: whether ``action`` is a class label.
        k: neighbours (3, as scikit-learn).
        seed: seed of the tie-breaking noise.

    Returns:
        [P] MI estimates (>= 0; 0 for a constant column).

    """
    action = np.asarray(action)
    values = np.asarray(values, dtype=np.float64)
    if action.ndim != 1 or values.ndim != 2 or values.shape[0] != action.shape[0]:
        raise ValueError(f"action must be [N] and values [N, P], got {action.shape} and {values.shape}")
    if not isinstance(k, int) or k < 1 or k >= action.shape[0]:
        raise ValueError(f"k must be an int in [1, N={action.shape[0]}), got {k!r}")
    rng = np.random.default_rng(seed)
    a = None if discrete else _scaled(action, rng)
    out = np.zeros(values.shape[1])
    for j in range(values.shape[1]):
        col = values[:, j]
        if np.ptp(col) == 0:
            continue
        c = _scaled(col, rng)
        out[j] = _mi_discrete(action, c, k) if discrete else _mi_continuous(a, c, k)
    return out


def _check_columns(values: np.ndarray, names: Sequence[str], what: str) -> None:
    if values.ndim != 2 or values.shape[1] != len(names):
        raise ValueError(f"{what} must be [N, {len(names)}] (one column per feature name), got shape {values.shape}")


def _num(v: float) -> float | None:
    """A JSON-safe float (NaN/inf -> None)."""
    v = float(v)
    return v if np.isfinite(v) else None
