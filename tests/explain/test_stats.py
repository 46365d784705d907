import numpy as np
import pytest
from scipy import integrate, stats

from mazone.explain.stats import (
    correlations,
    games_howell,
    mutual_information,
    normalize_attributions,
    one_sided_t_tests,
    strength,
    welch_anova,
)


def _rng(seed=0):
    return np.random.default_rng(seed)


def test_normalize_shares_sum_to_one():
    a = np.array([[1.0, -3.0, 0.0], [0.0, 0.0, 0.0], [-2.0, 2.0, 4.0]])
    s = normalize_attributions(a)
    np.testing.assert_allclose(s[0], [0.25, 0.75, 0.0])
    np.testing.assert_allclose(s[1], 0.0)
    np.testing.assert_allclose(s.sum(1), [1.0, 0.0, 1.0])


def test_t_tests_match_scipy_and_detect_known_effect():
    rng = _rng(1)
    n = 400
    groups = rng.integers(0, 2, n)
    shares = np.stack(
        [
            rng.normal(0.10, 0.05, n),  # clearly > 0.03
            rng.normal(0.03, 0.05, n),
        ],
        1,
    )  # at the null
    shares[groups == 1, 0] = rng.normal(0.0, 0.01, (groups == 1).sum())  # < 0.03 in group 1
    res = one_sided_t_tests(shares, groups, ["g0", "g1"], ["big", "null"])
    x = shares[groups == 0, 0]
    ref = stats.ttest_1samp(x, 0.03, alternative="greater")
    assert res["g0"]["big"]["t"] == pytest.approx(ref.statistic, rel=1e-10)
    assert res["g0"]["big"]["p"] == pytest.approx(ref.pvalue, rel=1e-10, abs=1e-300)
    ci = ref.confidence_interval(0.95)  # one-sided for 'greater': recompute two-sided
    half = stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x))
    assert res["g0"]["big"]["ci_low"] == pytest.approx(x.mean() - half)
    assert res["g0"]["big"]["ci_high"] == pytest.approx(x.mean() + half)
    assert ci.low == pytest.approx(x.mean() - stats.t.ppf(0.95, len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x)))
    assert res["g0"]["big"]["significant"] and not res["g1"]["big"]["significant"]
    assert res["g1"]["big"]["p"] > 0.99
    assert res["g0"]["null"]["n"] == (groups == 0).sum()


def test_t_tests_small_group_has_no_test():
    res = one_sided_t_tests(np.ones((3, 1)), np.array([0, 0, 1]), ["a", "b"], ["f"])
    assert res["b"]["f"]["t"] is None and res["b"]["f"]["significant"] is False


def test_welch_anova_and_games_howell_match_scipy():
    rng = _rng(2)
    sizes = [50, 80, 30]
    groups = np.repeat(np.arange(3), sizes)
    col_diff = np.concatenate(
        [rng.normal(m, s, k) for m, s, k in zip([0.1, 0.1, 0.3], [0.01, 0.05, 0.2], sizes, strict=True)]
    )
    col_same = rng.normal(0.2, 0.05, groups.size)
    shares = np.stack([col_diff, col_same], 1)
    names = ["diff", "same"]
    anova = welch_anova(shares, groups, ["a", "b", "c"], names, names)
    ref = stats.f_oneway(*[col_diff[groups == g] for g in range(3)], equal_var=False)
    assert anova["diff"]["F"] == pytest.approx(ref.statistic)
    assert anova["diff"]["p"] == pytest.approx(ref.pvalue)
    assert anova["diff"]["significant"] and not anova["same"]["significant"]
    gh = games_howell(shares, groups, ["a", "b", "c"], names, ["diff"])["diff"]
    ref = stats.tukey_hsd(*[col_diff[groups == g] for g in range(3)], equal_var=False)
    pairs = {(d["a"], d["b"]): d for d in gh}
    assert set(pairs) == {("a", "b"), ("a", "c"), ("b", "c")}
    assert pairs[("a", "c")]["p"] == pytest.approx(ref.pvalue[0, 2])
    assert pairs[("a", "c")]["mean_diff"] == pytest.approx(col_diff[:50].mean() - col_diff[130:].mean())
    assert pairs[("a", "c")]["significant"] and not pairs[("a", "b")]["significant"]


def test_welch_anova_skips_groups_with_one_sample():
    groups = np.array([0, 0, 0, 1, 1, 1, 2])
    col = np.array([0.1, 0.2, 0.15, 0.5, 0.6, 0.55, 9.0])
    res = welch_anova(col[:, None], groups, ["a", "b", "c"], ["f"], ["f"])
    assert res["f"]["groups"] == ["a", "b"]
    ref = stats.f_oneway(col[:3], col[3:6], equal_var=False)
    assert res["f"]["p"] == pytest.approx(ref.pvalue)


def test_welch_anova_with_a_constant_group():
    """A share exactly 0 in one group and varying in the others: Welch's weight of the constant
    group is infinite (scipy answers NaN); the floored variance gives the limit, significant,
    as Games-Howell says; three groups match Welch's formula with that variance."""
    rng = _rng(5)
    groups = np.repeat(np.arange(3), [20, 30, 25])
    col = np.concatenate([np.zeros(20), rng.uniform(0.1, 0.3, 30), rng.uniform(0.05, 0.4, 25)])
    names = ["f"]
    anova = welch_anova(col[:, None], groups, ["a", "b", "c"], names, names)["f"]
    assert anova["significant"] and anova["p"] < 1e-6
    gh = games_howell(col[:, None], groups, ["a", "b", "c"], names, names)["f"]
    assert all(d["significant"] for d in gh if d["a"] == "a")
    # two groups: Welch's ANOVA is Welch's t-test squared (the constant group's variance -> 0)
    two = welch_anova(col[:50, None], groups[:50], ["a", "b"], names, names)["f"]
    ref = stats.ttest_ind(col[:20] + rng.normal(0, 1e-9, 20), col[20:50], equal_var=False)
    assert two["F"] == pytest.approx(ref.statistic**2, rel=1e-3)
    # every group constant: no test
    const = welch_anova(np.repeat([0.0, 0.2, 0.1], [20, 30, 25])[:, None], groups, ["a", "b", "c"], names, names)
    assert const["f"]["F"] is None and const["f"]["p"] is None and not const["f"]["significant"]


@pytest.mark.parametrize("method", ["pearson", "spearman"])
def test_correlations_match_scipy(method):
    rng = _rng(3)
    x = rng.normal(size=(200, 3))
    y = np.stack(
        [2 * x[:, 0] + rng.normal(size=200), np.exp(x[:, 1]), rng.normal(size=200), np.round(x[:, 2])], 1
    )  # the last column has ties
    r, p = correlations(x, y, method)
    fn = stats.pearsonr if method == "pearson" else stats.spearmanr
    for i in range(3):
        for j in range(4):
            ref = fn(x[:, i], y[:, j])
            assert r[i, j] == pytest.approx(ref.statistic, abs=1e-12)
            assert p[i, j] == pytest.approx(ref.pvalue, rel=1e-8, abs=1e-300)
    if method == "spearman":
        assert r[1, 1] == pytest.approx(1.0)  # monotonic but nonlinear


def test_correlations_constant_column_is_nan():
    x = np.ones((10, 1))
    r, p = correlations(x, np.arange(10.0)[:, None])
    assert np.isnan(r[0, 0]) and np.isnan(p[0, 0])


def test_strength_bands():
    assert [strength(v) for v in (0.1, -0.39, 0.4, -0.8, 0.81, -0.95)] == [
        "weak",
        "weak",
        "moderate",
        "moderate",
        "strong",
        "strong",
    ]
    assert strength(None) is None and strength(float("nan")) is None


def test_mutual_information_gaussian_known_answer():
    rng = _rng(4)
    n = 3000
    x = rng.normal(size=n)
    rho = 0.8
    y = rho * x + np.sqrt(1 - rho**2) * rng.normal(size=n)
    mi = mutual_information(x, np.stack([y, rng.normal(size=n), np.ones(n)], 1), discrete=False)
    assert mi[0] == pytest.approx(-0.5 * np.log(1 - rho**2), abs=0.04)
    assert mi[1] < 0.02
    assert mi[2] == 0.0


def test_mutual_information_discrete_known_answer():
    rng = _rng(5)
    n = 3000
    labels = rng.integers(0, 2, n)
    x = rng.normal(size=n) + 2.0 * labels  # mixture 0.5 N(0,1) + 0.5 N(2,1)

    def mix(t):
        return 0.5 * (stats.norm.pdf(t) + stats.norm.pdf(t, 2.0))

    h_mix = integrate.quad(lambda t: -mix(t) * np.log(mix(t)), -12, 14)[0]
    truth = h_mix - 0.5 * np.log(2 * np.pi * np.e)  # I = h(X) - h(X | label)
    mi = mutual_information(labels, np.stack([x, rng.normal(size=n)], 1), discrete=True)
    assert mi[0] == pytest.approx(truth, abs=0.04)
    assert mi[1] < 0.02


def test_bad_arguments():
    with pytest.raises(ValueError, match="method"):
        correlations(np.ones((5, 1)), np.ones((5, 1)), "kendall")
    with pytest.raises(ValueError, match="groups"):
        one_sided_t_tests(np.ones((2, 1)), np.array([0, 3]), ["a"], ["f"])
    with pytest.raises(ValueError, match="shares"):
        one_sided_t_tests(np.ones((2, 2)), np.array([0, 0]), ["a"], ["f"])
    with pytest.raises(ValueError, match="k must"):
        mutual_information(np.ones(4), np.ones((4, 1)), discrete=False, k=9)
