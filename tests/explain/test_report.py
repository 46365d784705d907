import argparse
import csv
import json

import numpy as np
import pytest
import torch
from explain_fake_env import NAMES, FakeVectorEnv, ToyPolicy
from torch import nn

import mazone
from mazone.explain import cli
from mazone.explain.analysis import analyze
from mazone.explain.collect import collect_samples
from mazone.explain.report import write_report

torch.set_num_threads(1)

KEYS = (
    "features",
    "dead_inputs",
    "misnormalized_inputs",
    "t_tests",
    "welch_anova",
    "games_howell",
    "pearson",
    "spearman",
    "mutual_information",
    "expectations",
)


@pytest.fixture(scope="module")
def blocked_samples():
    policy = ToyPolicy(blocked=(NAMES.index("ego_accel"),))
    return collect_samples(FakeVectorEnv(), policy, 240, steps=12, seed=0, progress=False)


@pytest.mark.slow
def test_report_files_and_content(tmp_path, blocked_samples):
    stats = analyze(blocked_samples)
    paths = write_report(blocked_samples, stats, tmp_path / "rep")
    out = tmp_path / "rep"
    assert {"report.html", "stats.json", "samples.csv", "fig_boxplots.png"} <= set(paths)
    assert not list(out.glob(".*tmp"))  # atomic writes leave no temporary files
    data = json.loads((out / "stats.json").read_text())
    assert all(k in data for k in KEYS)
    assert [d["feature"] for d in data["dead_inputs"]] == ["ego_accel"]
    html = (out / "report.html").read_text()
    assert "data:image/png;base64," in html and "http://" not in html and "https://" not in html
    # model-check findings come first
    assert html.index("Model checks") < html.index("ego_accel") < html.index("<h2>Summary")
    assert "Dead inputs" in html
    for name in paths:
        if name.endswith(".png"):
            assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = list(csv.reader((out / "samples.csv").open()))
    assert len(rows) == 1 + len(blocked_samples)
    header = rows[0]
    col = header.index("attr_ego_speed")
    np.testing.assert_allclose(
        [float(r[col]) for r in rows[1:]], blocked_samples.attributions[:, 0], rtol=1e-5, atol=1e-7
    )
    assert header.index("slot_1_id") > header.index("raw_ego_speed")


def test_stats_json_correlation_shapes(blocked_samples):
    stats = analyze(blocked_samples)
    block = stats["spearman"]["attribution_vs_feature"]
    assert block["cols"] == ["ego_speed", "ego_accel", "ego_lateral", "ego_speed_limit"]
    assert block["rows"][4:] == ["neighbors_presence", "neighbors_x", "neighbors_vx"]
    assert set(block["groups"]) == {"all", "brake", "cruise", "accelerate"}
    all_r = block["groups"]["all"]["r"]
    assert len(all_r) == len(block["rows"]) and len(all_r[0]) == len(block["cols"])
    assert [o["slot"] for o in stats["objects"]] == ["neighbor_0", "neighbor_1"]
    occupied = blocked_samples.neighbor_ids[:, 0] >= 0
    assert stats["objects"][0]["occupied_fraction"] == pytest.approx(occupied.mean())
    assert list(stats["t_tests"]) == ["all", "brake", "cruise", "accelerate"]
    assert stats["t_tests"]["all"]["ego_speed"]["n"] == len(blocked_samples)
    assert sum(stats["t_tests"][g]["ego_speed"]["n"] for g in ("brake", "cruise", "accelerate")) == len(blocked_samples)
    out = stats["pearson"]["attribution_vs_output"]
    assert out["cols"] == ["accel", "steer"]
    mi = stats["mutual_information"]
    assert mi == sorted(mi, key=lambda r: -r["mi"])
    assert {r["kind"] for r in mi} == {"feature", "attribution"}
    # the explained output (the acceleration mean) is computed from the observation, the blocked
    # ego_accel input aside: features the actor reads carry information about it, the blocked
    # one none, and its (all-zero) attribution column none
    by_name = {r["name"]: r["mi"] for r in mi}
    assert by_name["ego_lateral"] > 0.05 and by_name["neighbor_0_x"] > 0.05
    assert by_name["ego_accel"] < 0.01
    assert by_name["attr_ego_accel"] == 0.0


def _args(tmp_path, **kw):
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    argv = [
        "--checkpoint",
        "x.pt",
        "--out",
        str(tmp_path / "out"),
        "--samples",
        "60",
        "--steps",
        "8",
        "--num-worlds",
        "2",
        "--every",
        "2",
        "--no-progress",
        "--json",
    ]
    for k, v in kw.items():
        argv += [f"--{k.replace('_', '-')}", str(v)]
    return parser.parse_args(argv)


class _EnginePolicy:
    """An untrained MLP for the engine's real observation (stands in for a checkpoint)."""

    action_type = "continuous"
    checkpoint: dict = {}

    def __init__(self, obs_dim):
        torch.manual_seed(0)
        self.actor = nn.Sequential(nn.Linear(obs_dim, 32), nn.Tanh(), nn.Linear(32, 2), nn.Tanh())

    def act(self, obs, deterministic=True):
        with torch.no_grad():
            return self.actor(obs)


@pytest.mark.slow
def test_cli_end_to_end_with_fake_env(tmp_path, monkeypatch, capsys):
    import mazone.policies.loader as loader

    policy = ToyPolicy()
    policy.checkpoint = {}
    monkeypatch.setattr(loader, "load_policy", lambda spec, scenario: policy)
    monkeypatch.setattr(mazone, "vector_env", lambda scenario, **kw: FakeVectorEnv())
    table = tmp_path / "exp.toml"
    table.write_text(
        '[[expectation]]\nname = "lat"\ndescription = "lateral while braking"\n'
        'kind = "group_greater"\nfeatures = ["ego_lateral"]\ngroups = ["brake"]\n'
    )
    assert cli.main(_args(tmp_path, baseline="zeros", expectations=table, precision="bfloat16")) == 0
    result = json.loads(capsys.readouterr().out)
    assert list(result["expectations"]) == ["lat"]
    assert result["samples"] == 60 and "report.html" in result["files"]
    assert (tmp_path / "out" / "stats.json").exists()
    stats = json.loads((tmp_path / "out" / "stats.json").read_text())
    assert stats["summary"]["baseline"] == "zeros" and stats["summary"]["ig_steps"] == 8
    assert stats["summary"]["ig_precision"] == "bfloat16"


@pytest.mark.slow
def test_cli_real_engine(tmp_path, monkeypatch, capsys):
    import mazone.policies.loader as loader

    probe = mazone.vector_env("highway", num_worlds=1)
    monkeypatch.setattr(loader, "load_policy", lambda spec, scenario: _EnginePolicy(probe.obs_dim))
    assert cli.main(_args(tmp_path, scenario="highway")) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["samples"] == 60
    stats = json.loads((tmp_path / "out" / "stats.json").read_text())
    assert stats["summary"]["raw_from_env"] is True
    assert stats["summary"]["delta_abs_max"] < 1e-3
    assert stats["misnormalized_inputs"] == [] and stats["dead_inputs"] == []


@pytest.mark.slow
def test_cli_shipped_highway_policy(tmp_path, capsys):
    """DESIGN's example: the shipped highway policy (``meta`` actions: the observation ends with
    the command group) with the default ``empty_road`` baseline."""
    assert cli.main(_args(tmp_path, checkpoint="pretrained", scenario="highway", steps=32)) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["samples"] == 60
    summary = json.loads((tmp_path / "out" / "stats.json").read_text())["summary"]
    assert summary["baseline"] == "empty_road"
    # IG's completeness gap on the trained network (50 steps measured: mean 0.005 of 0.72).
    assert summary["delta_abs_mean"] < 0.05 * summary["target_abs_mean"]


@pytest.mark.slow
def test_cli_rejects_bad_arguments(tmp_path, monkeypatch, capsys):
    import mazone.policies.loader as loader

    monkeypatch.setattr(loader, "load_policy", lambda spec, scenario: ToyPolicy())
    assert cli.main(_args(tmp_path, samples=1)) == 2
    assert "--samples must be >= 3" in capsys.readouterr().err
    (tmp_path / "afile").write_text("")  # --out is checked before the rollout
    assert cli.main(_args(tmp_path, out=str(tmp_path / "afile"))) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
    policy = ToyPolicy()
    policy.checkpoint = {}
    monkeypatch.setattr(loader, "load_policy", lambda spec, scenario: policy)
    monkeypatch.setattr(mazone, "vector_env", lambda scenario, **kw: FakeVectorEnv())
    assert cli.main(_args(tmp_path, samples=3)) == 0, capsys.readouterr().err  # the minimum works (MI: k = 2)


def test_cli_refuses_scripted_and_missing_checkpoints(tmp_path, capsys):
    assert cli.main(_args(tmp_path, checkpoint="scripted")) == 2
    assert "scripted controller has no network" in capsys.readouterr().err
    assert cli.main(_args(tmp_path, checkpoint=str(tmp_path / "missing.pt"))) == 2
    assert "error" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_cli_checks_action_dim_before_the_rollout(tmp_path, capsys):
    from mazone.cli import main

    base = ["explain", "--checkpoint", "pretrained", "--samples", "10", "--out", str(tmp_path / "out")]
    assert main(base + ["--scenario", "intersection", "--action-dim", "2"]) == 2
    assert "--action-dim must be in [0, 2)" in capsys.readouterr().err
    assert main(base + ["--scenario", "highway", "--action-dim", "1"]) == 2  # a discrete policy
    assert "applies to continuous policies" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_dispatcher_knows_explain():
    from mazone.cli import build_parser

    args = build_parser().parse_args(["explain", "--checkpoint", "pretrained", "--out", "r"])
    assert args.samples == 5000 and args.baseline == "empty_road" and args.steps == 50


@pytest.mark.slow
def test_report_with_a_dead_neighbour_slot_writes_strict_json(tmp_path):
    """A dead neighbour slot makes the braking expectation compare two all-zero share sets (a
    NaN t statistic): the report is still written, as strict JSON (the statistic null)."""
    blocked = tuple(i for i, n in enumerate(NAMES) if n.startswith("neighbor_0_"))
    samples = collect_samples(FakeVectorEnv(), ToyPolicy(blocked=blocked), 240, steps=12, seed=0, progress=False)
    stats = analyze(samples)
    assert {d["feature"] for d in stats["dead_inputs"]} >= {NAMES[i] for i in blocked}
    write_report(samples, stats, tmp_path / "rep")

    def refuse(token):
        raise AssertionError(f"non-strict JSON token {token}")

    data = json.loads((tmp_path / "rep" / "stats.json").read_text(), parse_constant=refuse)
    assert any(e["statistic"] is None and e["status"] == "fail" for e in data["expectations"])


def test_json_safe_maps_non_finite_floats_to_null():
    from mazone.explain.report import json_safe

    out = json_safe({"a": [1.0, float("nan"), np.float32("inf")], "b": (np.float64(2.5), "x", None, 3)})
    assert out == {"a": [1.0, None, None], "b": [2.5, "x", None, 3]}


def test_summary_reports_ig_convergence(blocked_samples):
    s = analyze(blocked_samples)["summary"]
    assert s["ig_steps"] == 12 and s["ig_max_steps"] == 16 * 12
    assert 0.0 <= s["ig_refined_fraction"] <= 1.0 and s["ig_converged_fraction"] == 1.0
    assert blocked_samples.ig_steps.shape == (len(blocked_samples),)
