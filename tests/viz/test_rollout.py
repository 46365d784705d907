import numpy as np
import pytest
import torch
from viz_helpers import FakeParallelEnv, FakePolicy, read_rows

from mazone.explain.ig import integrated_gradients, policy_output_fn
from mazone.viz.overlays import LINK_RADIUS_M, SHARE_FULL_SCALE
from mazone.viz.rerun_logger import RerunLogger
from mazone.viz.rollout import record_rollout

torch.set_num_threads(1)


def run(tmp_path, network, steps=10, discrete=False, **kwargs):
    env = FakeParallelEnv(network, max_steps=8, discrete=discrete)
    policy = FakePolicy(discrete=discrete)
    path = tmp_path / "roll.rrd"
    with RerunLogger(path) as lg:
        summary = record_rollout(env, policy, lg, steps, seed=0, **kwargs)
    return summary, read_rows(path), env, policy


def test_rollout_rows_events_and_reset(tmp_path, intersection_network):
    summary, rows, _, _ = run(tmp_path, intersection_network, steps=10, attributions=True)
    # 10 actions -> rows 0..10; the episode truncates after 8 steps, resets at row 9
    assert summary.steps == 10 and summary.episodes == 2
    assert summary.agents == 3 + 2  # learned_0..2, then learned_0..1 of episode 2
    assert summary.events == {"collision": 1, "timeout": 2}
    assert [s for s, _ in rows["/world/vehicles/learned"]] == list(range(11))
    # learned_0 collided on transition 2 -> 3: marker at row 3 where it was (it left the world)
    marks = rows["/world/events/collision"]
    assert marks[0][0] == 3
    np.testing.assert_allclose(marks[0][1]["Points2D:positions"], [[-60.0 + 2 * 1.0, 2.0]])
    log = [(s, r["TextLog:text"][0]) for s, r in rows["/world/events/log"]]
    assert (3, "learned_0: collision") in log and (9, "episode 2 starts") in log
    # learned_0's series: rows 0..2 with actions; its final reward (-0.9) at row 3
    rewards = [(s, r["Scalars:scalars"][0]) for s, r in rows["/agents/learned_0/reward/total"]]
    assert rewards[2] == (3, pytest.approx(-0.9))
    assert [s for s, _ in rows["/agents/learned_0/action/acceleration"]][:3] == [0, 1, 2]
    assert [s for s, _ in rows["/agents/learned_2/speed"]][:1] == [3]
    # learned_2 entered at row 3 with a new vehicle id and its own label
    labels = {s: r["LineStrips2D:labels"] for s, r in rows["/world/vehicles/learned"]}
    assert labels[3] == ["learned_1", "learned_2"]
    # overlays of learned_0 are cleared once it is gone
    assert [s for s, _ in rows["/world/attribution/learned_0"]] == [3]
    assert summary.attributions == len(rows["/attribution/decision"])
    assert summary.baseline == "zeros"  # the fake env builds no "empty_road" baseline
    assert log[0] == (0, "Integrated Gradients: 32 steps, baseline 'zeros'")


def test_auto_baseline_uses_the_scenario_empty_road(tmp_path, intersection_network):
    class WithBaseline(FakeParallelEnv):
        def baseline_observation(self, kind):
            assert kind == "empty_road"
            return torch.full((9,), 0.5)

    env = WithBaseline(intersection_network)
    with RerunLogger(tmp_path / "b.rrd") as lg:
        summary = record_rollout(env, FakePolicy(), lg, 2, attributions=True)
    assert summary.baseline == "empty_road"


def test_bar_chart_is_ig_of_the_selected_agent(tmp_path, intersection_network):
    _, rows, env, policy = run(
        tmp_path, intersection_network, steps=2, attributions=True, baseline="zeros", ig_steps=16
    )
    obs, _ = env.reset(seed=0)
    x = torch.from_numpy(np.stack([obs["learned_0"]]))
    attr, delta = integrated_gradients(
        policy_output_fn(policy.actor, "continuous"), x, torch.zeros(9), steps=16, target=0
    )
    bars = rows["/attribution/features"][0][1]["BarChart:values"][0]["buffer"]
    np.testing.assert_allclose(bars, attr[0].numpy(), rtol=1e-5, atol=1e-7)
    decision = rows["/attribution/decision"][0][1]["TextLog:text"][0]
    assert decision.startswith("learned_0: acceleration ") and "| IG delta " in decision
    # neighbor link widths follow the slot shares: |slot attribution| / sum |attribution|
    share = attr[0, 3:6].abs().sum() / attr[0].abs().sum()
    radius = rows["/world/attribution/learned_0/links"][0][1]["LineStrips2D:radii"][0]
    lo, hi = LINK_RADIUS_M
    strength = min(float(share) / SHARE_FULL_SCALE, 1.0)
    assert radius == pytest.approx(lo + (hi - lo) * strength, rel=1e-5)


def test_discrete_policy_logs_probabilities(tmp_path, intersection_network):
    _, rows, _, _ = run(tmp_path, intersection_network, steps=3, discrete=True, attributions=True)
    probs = [r["Scalars:scalars"][0] for _, r in rows["/agents/learned_1/action_prob/slower"]]
    assert len(probs) == 4 and all(0 <= p <= 1 for p in probs)  # rows 0..3
    masked = [r["Scalars:scalars"][0] for _, r in rows["/agents/learned_1/action_prob/faster"]]
    assert masked == [0.0] * 4  # the action mask forbids action 2
    assert "(p=" in rows["/attribution/decision"][0][1]["TextLog:text"][0]


def test_rollout_without_attributions_and_bad_arguments(tmp_path, intersection_network):
    summary, rows, _, _ = run(tmp_path, intersection_network, steps=4)
    assert summary.attributions == 0 and "/attribution/features" not in rows
    assert len(rows["/agents/learned_1/speed"]) == 5
    env = FakeParallelEnv(intersection_network)
    lg = RerunLogger(None)
    with pytest.raises(ValueError, match="steps"):
        record_rollout(env, FakePolicy(), lg, 0)
    with pytest.raises(ValueError, match="baseline"):
        record_rollout(env, FakePolicy(), lg, 3, baseline="mean")
    with pytest.raises(ValueError, match="explain_output"):
        record_rollout(env, FakePolicy(), lg, 3, attributions=True, explain_output=2)


def test_lookup_xy_marks_empty_and_absent_slots():
    from mazone.viz.frame import empty_vehicle_frame
    from mazone.viz.rollout import _lookup_xy

    frame = FakeParallelEnv.__new__(FakeParallelEnv)
    frame.cars = {5: [1.0, 2.0, 0.0, 0.0, True], 3: [7.0, 8.0, 0.0, 0.0, False]}
    vf = frame.vehicle_frame()
    xy = _lookup_xy(vf, np.array([[3, -1], [9, 5]]))
    np.testing.assert_array_equal(xy[0, 0], [7.0, 8.0])
    np.testing.assert_array_equal(xy[1, 1], [1.0, 2.0])
    assert np.isnan(xy[0, 1]).all() and np.isnan(xy[1, 0]).all()
    assert np.isnan(_lookup_xy(empty_vehicle_frame(), np.array([1]))).all()
