import numpy as np
import pytest
import torch
from explain_fake_env import NAMES, FakeVectorEnv, MisnormalizingEnv, ToyPolicy

from mazone.explain.analysis import analyze
from mazone.explain.checks import (
    DEFAULT_EXPECTATIONS,
    Expectation,
    dead_inputs,
    evaluate_expectations,
    load_expectations,
    misnormalized_inputs,
)
from mazone.explain.collect import collect_samples

torch.set_num_threads(1)


def _stats(env, policy, n=300):
    samples = collect_samples(env, policy, n, steps=16, seed=0, progress=False)
    return analyze(samples)


@pytest.mark.parametrize("with_raw", [False, True])
def test_clean_model_is_not_flagged(with_raw):
    stats = _stats(FakeVectorEnv(with_raw=with_raw), ToyPolicy())
    assert stats["dead_inputs"] == []
    assert stats["misnormalized_inputs"] == []
    assert ("mismatch_fraction" in stats["observed_ranges"][0]) == with_raw


def test_blocked_input_is_flagged_dead():
    accel = NAMES.index("ego_accel")
    stats = _stats(FakeVectorEnv(), ToyPolicy(blocked=(accel,)))
    assert [d["feature"] for d in stats["dead_inputs"]] == ["ego_accel"]
    assert stats["dead_inputs"][0]["max_share"] == 0.0


def test_detached_neighbor_slot_is_flagged_dead():
    policy = ToyPolicy()
    net = policy.actor.net

    class Detaching(torch.nn.Module):  # a concatenation that detaches the neighbour block
        def forward(self, obs):
            return torch.tanh(net(torch.cat([obs[:, :7], obs[:, 7:].detach()], dim=1)))

    policy.actor = Detaching()
    dead = {d["feature"] for d in _stats(FakeVectorEnv(), policy)["dead_inputs"]}
    assert dead == {"neighbor_1_presence", "neighbor_1_x", "neighbor_1_vx"}


@pytest.mark.parametrize(("clip", "kind"), [(False, "outside"), (True, "pinned")])
def test_misnormalized_input_is_flagged(clip, kind):
    lateral = NAMES.index("ego_lateral")
    stats = _stats(MisnormalizingEnv(lateral, clip), ToyPolicy())
    found = [(m["feature"], m["kind"]) for m in stats["misnormalized_inputs"]]
    assert found == [("ego_lateral", kind)]


def test_misnormalized_input_with_env_raw_values_is_a_mismatch():
    lateral = NAMES.index("ego_lateral")
    stats = _stats(MisnormalizingEnv(lateral, True, with_raw=True), ToyPolicy())
    found = {(m["feature"], m["kind"]) for m in stats["misnormalized_inputs"]}
    assert found == {("ego_lateral", "mismatch")}


def test_raw_range_declared_too_narrow_is_flagged():
    rng = np.random.default_rng(1)
    raw = np.stack([rng.uniform(-8, 8, 500), rng.uniform(0, 40, 500)], 1)
    low, high = np.array([-4.0, 0.0]), np.array([4.0, 40.0])  # lateral declared (-4, 4)
    obs = np.clip(2 * (raw - low) / (high - low) - 1, -1, 1)
    found, ranges = misnormalized_inputs(obs, ["lat", "speed"], raw=raw, feature_low=low, feature_high=high)
    assert [(f["feature"], f["kind"]) for f in found] == [("lat", "raw_outside")]
    assert found[0]["fraction"] == pytest.approx(0.5, abs=0.06)
    assert ranges[1]["mismatch_fraction"] == 0.0 and ranges[1]["raw_outside_fraction"] == 0.0


def test_natural_bound_is_not_flagged_with_raw_values():
    # cos of an aligned heading sits exactly on its declared bound: legitimate with raw values
    rng = np.random.default_rng(2)
    raw = np.where(rng.random(400) < 0.8, 1.0, np.cos(rng.uniform(0, 0.5, 400)))[:, None]
    low, high = np.array([-1.0]), np.array([1.0])
    found, _ = misnormalized_inputs(raw.copy(), ["cos_h"], raw=raw, feature_low=low, feature_high=high)
    assert found == []
    found, _ = misnormalized_inputs(raw.copy(), ["cos_h"])  # the raw-less heuristic fires
    assert [f["kind"] for f in found] == ["pinned"]


def test_misnormalized_ignores_empty_slots_and_binary_flags():
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, (200, 3))
    obs[:, 0] = np.where(rng.random(200) < 0.5, -1.0, 1.0)  # binary flag: pinned is normal
    obs[:100, 1:] = -1.0  # padding of empty slots sits at the bound
    ids = np.where(np.arange(200) < 100, -1, 5)[:, None]
    layout = {"ego": slice(0, 1), "neighbor_0": slice(1, 3)}
    found, ranges = misnormalized_inputs(obs, ["flag", "n0_a", "n0_b"], layout, ids)
    assert found == []
    assert ranges[1]["samples"] == 100
    found, _ = misnormalized_inputs(obs, ["flag", "n0_a", "n0_b"])
    assert {f["feature"] for f in found} == {"n0_a", "n0_b"}


def test_dead_inputs_ignores_features_equal_to_the_baseline():
    obs = np.zeros((50, 2))
    obs[:, 1] = np.linspace(-1, 1, 50)
    shares = np.zeros((50, 2))
    shares[:, 1] = 1.0
    assert dead_inputs(shares, obs, np.zeros(2), ["at_baseline", "used"]) == []
    shares[:, 1] = 0.0
    assert [d["feature"] for d in dead_inputs(shares, obs, np.zeros(2), ["a", "b"])] == ["b"]


def _synthetic(n=400, seed=0):
    rng = np.random.default_rng(seed)
    groups = rng.integers(0, 3, n)  # brake, cruise, accelerate
    speed = rng.uniform(0, 30, n)
    front = np.where(groups == 0, 0.4, 0.1) + rng.normal(0, 0.05, n)
    limit = speed / 100 + rng.normal(0, 0.02, n)
    shares = {
        "neighbor_0_x": front * 0.5,
        "neighbor_0_vx": front * 0.5,
        "ego_speed_limit": limit,
        "neighbors_x": 0.3 - speed / 200,
        "neighbors_y": np.full(n, 0.01),
    }
    return shares, {"ego_speed": speed}, groups


def test_expectations_pass_fail_and_skip():
    shares, values, groups = _synthetic()
    res = {
        r["name"]: r
        for r in evaluate_expectations(DEFAULT_EXPECTATIONS, shares, values, groups, ("brake", "cruise", "accelerate"))
    }
    near = res["nearest_car_while_braking"]
    assert near["status"] == "pass" and near["p"] < 1e-10
    assert near["matched_features"] == ["neighbor_0_x", "neighbor_0_vx"]
    assert res["speed_limit_with_speed"]["status"] == "pass"
    assert res["speed_limit_with_speed"]["statistic"] > 0.5
    # attention to positions falls with speed: contrary to the expectation (as in the paper)
    pos = res["neighbor_positions_with_speed"]
    assert pos["status"] == "fail" and pos["statistic"] < -0.9
    lat = res["lateral_position_in_lane_changes"]
    assert lat["status"] == "skipped" and "ego_lateral" in lat["reason"]


def test_expectation_fails_when_effect_reversed_and_skips_missing_group():
    shares, values, groups = _synthetic(seed=1)
    shares["neighbor_0_x"] = np.where(groups == 0, 0.01, 0.3)
    e = Expectation("front", "front car while braking", "group_greater", ("neighbor_0_x",), groups=("brake",))
    (res,) = evaluate_expectations([e], shares, values, groups, ("brake", "cruise", "accelerate"))
    assert res["status"] == "fail" and res["passed"] is False and res["p"] > 0.99
    (res,) = evaluate_expectations([e], shares, values, groups, ("SLOWER", "IDLE", "FASTER"))
    assert res["status"] == "skipped"


def test_expectation_with_min_strength_and_versus():
    shares, values, groups = _synthetic(seed=2)
    strong = Expectation("lim", "", "correlation", ("ego_speed_limit",), value="ego_speed", min_abs=0.99)
    (res,) = evaluate_expectations([strong], shares, values, groups, ("brake", "cruise", "acc"))
    assert res["status"] == "fail" and 0.5 < res["statistic"] < 0.99
    versus = Expectation("v", "", "group_greater", ("neighbor_0_*",), groups=("brake",), versus=("cruise",))
    (res,) = evaluate_expectations([versus], shares, values, groups, ("brake", "cruise", "acc"))
    assert res["status"] == "pass"
    assert res["mean_elsewhere"] == pytest.approx(
        (shares["neighbor_0_x"] + shares["neighbor_0_vx"])[groups == 1].mean()
    )


def test_load_expectations_from_toml(tmp_path):
    path = tmp_path / "exp.toml"
    path.write_text(
        '[[expectation]]\nname = "front"\ndescription = "front car while braking"\n'
        'kind = "group_greater"\nfeatures = ["neighbor_0_*"]\ngroups = ["brake"]\n\n'
        '[[expectation]]\nname = "lim"\ndescription = "limit with speed"\nkind = "correlation"\n'
        'features = ["ego_speed_limit"]\nvalue = "ego_speed"\nsign = -1\nmin_abs = 0.2\n'
    )
    front, lim = load_expectations(path)
    assert front == Expectation(
        "front", "front car while braking", "group_greater", ("neighbor_0_*",), groups=("brake",)
    )
    assert lim.sign == -1 and lim.min_abs == 0.2 and lim.value == "ego_speed"


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ('[[expectation]]\nname="a"\ndescription=""\nkind="x"\nfeatures=["f"]\n', "kind must"),
        ('[[expectation]]\nname="a"\ndescription=""\nkind="correlation"\nfeatures=["f"]\n', "needs 'value'"),
        (
            '[[expectation]]\nname="a"\ndescription=""\nkind="group_greater"\nfeatures=["f"]\ncolour="red"\n',
            "unknown key",
        ),
        ('[[expectation]]\nname="a"\nkind="group_greater"\n', "missing key"),
        ('title = "none"\n', "one or more"),
    ],
)
def test_load_expectations_rejects_bad_tables(tmp_path, text, match):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        load_expectations(path)
    with pytest.raises(ValueError, match="does not exist"):
        load_expectations(tmp_path / "missing.toml")


def test_absent_slots_of_other_families_are_not_judged():
    """An absent ``marker_k`` (type at -1, other features zero by convention) is not mis-normalized."""
    from mazone.explain.checks import misnormalized_inputs

    rng = np.random.default_rng(0)
    n = 400
    present = rng.uniform(size=n) < 0.5
    kind = np.where(present, rng.choice([0.0, 1.0], n), -1.0)  # normalized type: -1 none
    rng_raw = np.where(present, rng.uniform(10, 75, n), 0.0)  # raw range [0, 75] m
    rng_norm = np.where(present, 2 * rng_raw / 75 - 1, 0.0)  # absent: 0 by convention
    obs = np.stack([kind, rng_norm], 1)
    raw = np.stack([np.where(present, kind, 0.0), rng_raw], 1)
    names = ["marker_0_type", "marker_0_range"]
    layout = {"marker_0": slice(0, 2)}
    found, _ = misnormalized_inputs(
        obs, names, layout, raw=raw, feature_low=np.array([-1.0, 0.0]), feature_high=np.array([1.0, 75.0])
    )
    assert not found
    found_without_layout, _ = misnormalized_inputs(
        obs, names, None, raw=raw, feature_low=np.array([-1.0, 0.0]), feature_high=np.array([1.0, 75.0])
    )
    assert any(f["feature"] == "marker_0_range" for f in found_without_layout)
