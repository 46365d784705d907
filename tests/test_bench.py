"""``mazone bench`` runs end to end (a quick run; figures are reported, never asserted)."""

import json

import pytest

from mazone import bench


def test_bench_vector_reports_consistent_figures():
    r = bench.bench_vector("intersection", num_worlds=4, num_learned=2, steps=3)
    assert sorted(r["blocks_agent_steps_per_s"])[1] == r["agent_steps_per_s"]
    assert r["agent_steps_per_s"] > 0 and r["vehicle_steps_per_s"] >= r["agent_steps_per_s"] * 0.5
    assert abs(r["sim_agent_seconds_per_wall_s"] - r["agent_steps_per_s"] * 0.1) < 1e-6 * r["agent_steps_per_s"]


def test_bench_pettingzoo_runs():
    r = bench.bench_pettingzoo("highway", steps=3)
    assert r["steps"] == 3 and r["env_steps_per_s"] > 0
    blocks = r["blocks_env_steps_per_s"]
    assert len(blocks) == r["repeats"] == 3 and sorted(blocks)[1] == r["env_steps_per_s"]


@pytest.mark.slow
def test_bench_pettingzoo_in_a_fresh_process():
    r = bench.bench_pettingzoo_fresh("intersection", steps=3, compile=False, repeats=1, threads=1)
    assert r["scenario"] == "intersection" and not r["compile"] and r["env_steps_per_s"] > 0


def test_bench_training_reports_the_timed_iterations():
    import pytest
    import torch

    before = torch.get_num_threads()
    r = bench.bench_training(iterations=3, threads=1, num_worlds=4, num_steps_per_env=4, compile=False)
    assert not r["compile"] and r["build_s"] > 0
    assert torch.get_num_threads() == before  # restored
    assert r["torch_threads"] == 1 and r["samples_per_iteration"] == 4 * 4 * 4
    rates = r["iterations_agent_steps_per_s"]
    assert r["iterations"] == len(rates) == 3  # the 2 warm-up iterations are not in the figures
    assert sorted(rates)[1] == r["agent_steps_per_s"] > 0
    assert r["collect_agent_steps_per_s"] > r["agent_steps_per_s"] and r["update_s"] > 0
    with pytest.raises(ValueError, match="iterations"):
        bench.bench_training(iterations=0)
    with pytest.raises(ValueError, match="imitation_iterations"):
        bench.bench_training(iterations=1, imitation_iterations=3)


@pytest.mark.slow
def test_bench_training_in_a_fresh_process():
    r = bench.bench_training_fresh(1, 1, num_worlds=2, num_steps_per_env=2, compile=False)
    assert r["torch_threads"] == 1 and r["num_worlds"] == 2 and r["iterations"] == 1


def test_bench_json_is_one_line(monkeypatch, capsys):
    """``--json`` prints the run's figures as one JSON object on one stdout line."""
    import argparse

    res = {"vector_env": [{"scenario": "intersection", "num_worlds": 2}], "ratio": 1.5}
    monkeypatch.setattr(bench, "run", lambda quick, threads, scenarios: res)
    args = argparse.Namespace(json=True, quick=True, threads=1, scenarios=list(bench.BENCH_SCENARIOS))
    assert bench.main(args) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 1 and json.loads(lines[0]) == res


@pytest.mark.slow
def test_bench_memory_in_a_fresh_process():
    """The fresh process measures its own peak, not this one's (``ru_maxrss`` would carry this
    process's 1 GiB peak into it, and the growth would read 0)."""
    import torch

    big = torch.ones(256 * 2**20)  # 1 GiB resident in this process
    r = bench.bench_memory_fresh(num_worlds=8, steps=1, threads=1)
    del big
    assert r["num_worlds"] == 8 and r["torch_threads"] == 1 and r["peak_rss_mib"] < 1024
    assert r["peak_rss_mib"] > r["peak_rss_growth_mib"] >= 0


def test_fresh_process_failures_name_the_benchmark():
    import pytest

    with pytest.raises(RuntimeError, match="(?s)memory benchmark failed:.*boom"):
        bench._run_fresh("raise SystemExit('boom')", "memory benchmark")
    with pytest.raises(RuntimeError, match="training benchmark printed nothing"):
        bench._run_fresh("pass", "training benchmark")
