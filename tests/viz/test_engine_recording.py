"""record_rollout on the real mazone intersection env (scripted policy, and a linear network)."""

import numpy as np
import torch
from viz_helpers import FakePolicy, read_rows

from mazone.envs import intersection_v0
from mazone.policies.loader import load_policy
from mazone.viz.frame import RoadDrawing, VehicleFrame
from mazone.viz.render import LEARNED_RGB, render_top_down
from mazone.viz.rerun_logger import RerunLogger
from mazone.viz.rollout import record_policy, record_rollout

torch.set_num_threads(1)


def test_engine_hooks_feed_the_viz():
    env = intersection_v0.parallel_env(num_learned=2, render_mode="rgb_array")
    env.reset(seed=1)
    raw = env.unwrapped
    drawing, frame = raw.road_drawing(), raw.vehicle_frame()
    assert isinstance(drawing, RoadDrawing) and isinstance(frame, VehicleFrame)
    drawing.validate()
    frame.validate()
    assert frame.learned.sum() == 2
    assert set(raw.agent_vehicle_ids.values()) <= set(frame.id.tolist())
    img = render_top_down(drawing, frame)
    assert img.shape == (600, 600, 3)
    assert np.all(img == np.asarray(LEARNED_RGB, np.uint8), axis=-1).any()
    np.testing.assert_array_equal(env.render(), img)


def test_scripted_recording_on_the_engine(tmp_path):
    env = intersection_v0.parallel_env(num_learned=2)
    path = tmp_path / "eng.rrd"
    with RerunLogger(path) as lg:
        summary = record_rollout(env, load_policy("scripted", "intersection"), lg, 15, seed=0)
    rows = read_rows(path)
    assert [s for s, _ in rows["/world/vehicles/learned"]] == list(range(16))
    assert len(rows["/world/road/surface"][0][1]["LineStrips2D:strips"]) == 20
    speeds = rows["/agents/learned_0/speed"]
    assert len(speeds) >= 10 and all(r["Scalars:scalars"][0] >= 0 for _, r in speeds)
    terms = {p.rsplit("/", 1)[1] for p in rows if p.startswith("/agents/learned_0/reward/")}
    assert {"total", "progress"} <= terms
    # every term has a row where the total has one: from the first step on (a reset earns nothing)
    steps = {t: [s for s, _ in rows[f"/agents/learned_0/reward/{t}"]] for t in terms}
    assert steps["total"][0] >= 1 and all(v == steps["total"] for v in steps.values())
    assert summary.agents >= 2


def test_attributions_on_the_engine(tmp_path):
    env = intersection_v0.parallel_env(num_learned=2)
    obs_dim = len(env.unwrapped.feature_names)
    path = tmp_path / "att.rrd"
    with RerunLogger(path) as lg:
        summary = record_rollout(env, FakePolicy(obs_dim=obs_dim), lg, 6, seed=0, attributions=True, ig_steps=8)
    rows = read_rows(path)
    assert summary.attributions == len(rows["/attribution/decision"]) >= 6
    bars = rows["/attribution/features"][0][1]["BarChart:values"][0]["buffer"]
    assert len(bars) == obs_dim
    links = rows["/world/attribution/learned_0/links"]
    assert len(links) >= 5
    # links start at the ego car
    first = np.array(links[0][1]["LineStrips2D:strips"][0])
    cars = rows["/world/vehicles/learned"][0][1]
    k = cars["LineStrips2D:labels"].index("learned_0")
    learned0 = np.array(cars["LineStrips2D:strips"][k])[:4]
    np.testing.assert_allclose(first[0], learned0.mean(axis=0), atol=1e-3)


def test_record_policy_on_the_engine(tmp_path):
    out = tmp_path / "rec" / "iter_1.rrd"
    summary = record_policy(load_policy("scripted", "intersection"), "intersection", out, 5, num_learned=3, seed=2)
    rows = read_rows(out)
    assert summary.steps == 5 and len(rows["/world/vehicles/learned"]) == 6
    assert len(rows["/world/vehicles/learned"][0][1]["LineStrips2D:labels"]) == 3


def test_masked_discrete_policy_on_the_highway(tmp_path):
    from mazone.envs import highway_v0

    env = highway_v0.parallel_env(num_learned=2, action_type="maneuver")
    names = env.unwrapped.action_names
    policy = FakePolicy(obs_dim=len(env.unwrapped.feature_names), discrete=True, n_outputs=len(names))
    path = tmp_path / "hw.rrd"
    with RerunLogger(path) as lg:
        summary = record_rollout(env, policy, lg, 4, seed=0, attributions=True, ig_steps=8)
    rows = read_rows(path)
    assert summary.attributions >= 8
    probs = np.array(
        [[rows[f"/agents/learned_0/action_prob/{n}"][t][1]["Scalars:scalars"][0] for n in names] for t in range(4)]
    )
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, atol=1e-5)
    decision = rows["/attribution/decision"][0][1]["TextLog:text"][0]
    assert any(f": {n} (p=" in decision for n in names)
