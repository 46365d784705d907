"""The highway-env reference timing used by ``mazone bench``."""

import warnings

import pytest

from mazone.bench_reference import measure_highway_env


@pytest.mark.slow
def test_measure_highway_env_reports_consistent_figures():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = measure_highway_env(num_agents=4, steps=5, seed=0, duration=2)
    assert result["steps"] == 5
    assert result["config"]["env_id"] == "intersection-v1"
    assert result["config"]["num_agents"] == 4
    # 2 s episodes at 1 Hz: resets after every second step.
    assert result["episodes"] == 3
    assert 5 <= result["agent_steps"] <= 4 * 5
    assert 0 < result["step_wall_s"] <= result["wall_s"]
    assert result["agent_steps_per_s"] == pytest.approx(result["agent_steps"] / result["wall_s"])
    assert result["sim_agent_seconds_per_wall_s"] == pytest.approx(
        result["agent_steps"] * result["policy_period_s"] / result["wall_s"]
    )
    assert result["policy_period_s"] == 1.0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(num_agents=5), "num_agents"),
        (dict(num_agents=0), "num_agents"),
        (dict(steps=0), "steps"),
    ],
)
def test_measure_highway_env_rejects_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        measure_highway_env(**kwargs)
