import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader
from viz_helpers import read_rows

from mazone.viz.frame import VehicleEvent, VehicleFrame, road_drawing_from_network
from mazone.viz.overlays import polygon_scanlines, share_colors, tint_colors, vehicle_trails
from mazone.viz.rerun_logger import RerunLogger

FEATURES = [f"f{k}" for k in range(6)]
AREA = np.array([[-15.0, -15.0], [15.0, -15.0], [15.0, 15.0], [-15.0, 15.0]])


def moving_frame(t, n=5, n_learned=2, ids=None):
    ids = np.arange(n, dtype=np.int64) if ids is None else np.asarray(ids, dtype=np.int64)
    x = -30.0 + 2.0 * t + 3.0 * np.arange(n)
    return VehicleFrame(
        id=ids,
        x=x,
        y=np.linspace(-10.0, 10.0, n),
        heading=np.zeros(n),
        speed=np.full(n, 8.0),
        length=np.full(n, 5.0),
        width=np.full(n, 2.0),
        learned=np.arange(n) < n_learned,
        route={int(ids[i]): np.array([[-40.0, 0.0], [40.0, 0.0]]) for i in range(n_learned)},
    )


def agent_values(t, vid):
    return {
        "vehicle_id": vid,
        "speed": 8.0 + t,
        "action": [0.5 * t, -0.1],
        "action_probs": [0.25, 0.75],
        "action_labels": ["slow", "fast"],
        "reward_terms": {"progress": 0.1 * t, "collision": 0.0},
        "reward": 0.1 * t,
    }


def log_episode(path, network, steps=12, **kwargs):
    rng = np.random.default_rng(0)
    with RerunLogger(path, action_names=("acceleration", "steering"), **kwargs) as lg:
        lg.log_road(road_drawing_from_network(network, intersection_area=AREA))
        for t in range(steps):
            frame = moving_frame(t)
            agents = {"learned_0": agent_values(t, 0), "learned_1": agent_values(t, 1)}
            events = [VehicleEvent("collision", 3, 1.0, 2.0)] if t == 5 else []
            lg.log_step(t, frame, agents, events)
            for name, vid in (("learned_0", 0), ("learned_1", 1)):
                lg.log_attribution(
                    t,
                    name,
                    (frame.x[vid], frame.y[vid]),
                    np.stack([frame.x[2:], frame.y[2:]], axis=1),
                    np.array([0.5, 0.3, np.nan]),
                    FEATURES,
                    rng.normal(size=6),
                    f"accel {0.5 * t:+.1f}",
                )
        assert not path.exists()  # moved into place only on close
    return read_rows(path)


def test_recording_contract(tmp_path, intersection_network, intersection_drawing):
    path = tmp_path / "run.rrd"
    rows = log_episode(path, intersection_network, steps=12)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.rrd"]  # no temp file left
    for e in ("surface", "intersection", "centers", "markings/continuous", "markings/striped"):
        ((step, _),) = rows[f"/world/road/{e}"]
        assert step is None  # static
    ((_, surface),) = rows["/world/road/surface"]
    assert len(surface["LineStrips2D:strips"]) == intersection_drawing.num_lanes
    for e in ("learned", "scripted", "headings", "trails"):
        assert [s for s, _ in rows[f"/world/vehicles/{e}"]] == list(range(12))
    assert len(rows["/world/vehicles/routes"]) == 1  # routes re-logged only when they change
    first = rows["/world/vehicles/learned"][0][1]
    assert first["LineStrips2D:labels"] == ["learned_0", "learned_1"]
    outline = np.array(first["LineStrips2D:strips"][0])
    assert outline.shape == (5, 2) and np.allclose(outline[0], outline[-1])  # closed
    np.testing.assert_allclose(outline[:4].mean(axis=0), [-30.0, -10.0], atol=1e-4)
    scripted = rows["/world/vehicles/scripted"][0][1]
    assert scripted["LineStrips2D:labels"] == ["#2", "#3", "#4"]
    # trails grow one point per step
    trails = [r["LineStrips2D:strips"] for _, r in rows["/world/vehicles/trails"]]
    assert trails[0] == []  # one position is not a trail yet
    assert [len(s) for s in trails[1]] == [2] * 5
    assert [len(s) for s in trails[-1]] == [12] * 5
    np.testing.assert_allclose(np.array(trails[-1][0])[:, 0], -30.0 + 2.0 * np.arange(12))
    for name in ("learned_0", "learned_1"):
        base = f"/agents/{name}"
        for series in (
            "speed",
            "action/acceleration",
            "action/steering",
            "action_prob/slow",
            "action_prob/fast",
            "reward/progress",
            "reward/collision",
            "reward/total",
        ):
            assert len(rows[f"{base}/{series}"]) == 12, series
        speeds = [r["Scalars:scalars"][0] for _, r in rows[f"{base}/speed"]]
        np.testing.assert_allclose(speeds, 8.0 + np.arange(12))
        for part in ("links", "attended"):
            assert len(rows[f"/world/attribution/{name}/{part}"]) == 12
    links = rows["/world/attribution/learned_0/links"][0][1]
    assert len(links["LineStrips2D:strips"]) == 2  # the NaN-share slot is not drawn
    radii = links["LineStrips2D:radii"]
    assert radii[0] > radii[1]  # width by share
    # bar chart for the selected agent only; one decision line per agent and step
    assert len(rows["/attribution/features"]) == 12
    decisions = [r["TextLog:text"][0] for _, r in rows["/attribution/decision"]]
    assert len(decisions) == 24 and decisions[0].startswith("learned_0: accel +0.0 | top: f")
    assert len(rows["/attribution/feature_names"]) == 1
    # the collision marker stays for event_persist_steps, then is cleared
    ((step, log),) = rows["/world/events/log"]
    assert step == 5 and log["TextLog:text"] == ["#3: collision"]
    markers = rows["/world/events/collision"]
    assert markers[0][0] == 5 and len(markers[0][1]["Points2D:positions"]) == 1
    reader = RrdReader(path)
    assert len(reader.blueprints()) == 1
    assert reader.recordings()[0].application_id == "mazone"


def test_event_markers_expire(tmp_path):
    path = tmp_path / "ev.rrd"
    with RerunLogger(path, event_persist_steps=3) as lg:
        for t in range(8):
            ev = [VehicleEvent("arrived", 1, 0.0, 0.0, "learned_0")] if t == 1 else []
            lg.log_step(t, moving_frame(t), None, ev)
    rows = read_rows(path)
    marks = [(s, len(r["Points2D:positions"])) for s, r in rows["/world/events/arrived"]]
    assert marks == [(1, 1), (4, 0)]


def test_selection_follows_live_agents_and_overlays_clear(tmp_path):
    path = tmp_path / "sel.rrd"
    with RerunLogger(path) as lg:
        for t in range(4):
            names = ["learned_0", "learned_1"] if t < 2 else ["learned_1", "learned_2"]
            frame = moving_frame(t)
            lg.log_step(t, frame, {n: {"vehicle_id": i} for i, n in enumerate(names)})
            for n in names:
                lg.log_attribution(t, n, (0.0, 0.0), np.zeros((1, 2)), [1.0], ["a"], [1.0], "x")
            assert lg.selected_agent == ("learned_0" if t < 2 else "learned_1")
    rows = read_rows(path)
    # learned_0 left at step 2: its overlay subtree is cleared there
    cleared = rows["/world/attribution/learned_0"]
    assert [s for s, _ in cleared] == [2]
    assert any("Clear" in k for k in cleared[0][1])
    assert len(rows["/attribution/features"]) == 4


def test_caller_stream(tmp_path):
    rec = rr.RecordingStream("mine")
    rec.save(tmp_path / "mine.rrd")
    with RerunLogger(recording=rec) as lg:
        lg.log_step(0, moving_frame(0))
    rec.log("after", rr.TextLog("still mine"))  # the logger did not disconnect the caller's sink
    rec.disconnect()
    rows = read_rows(tmp_path / "mine.rrd")
    assert "/world/vehicles/learned" in rows and "/after" in rows


def test_own_stream_not_global(tmp_path):
    assert rr.get_global_data_recording() is None
    lg = RerunLogger(tmp_path / "x.rrd")
    lg.log_step(0, moving_frame(0))
    assert rr.get_global_data_recording() is None
    lg.close()
    lg.close()  # idempotent
    assert (tmp_path / "x.rrd").exists()
    with pytest.raises(RuntimeError, match="closed"):
        lg.log_step(1, moving_frame(1))


def test_rejects_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match=r"\.rrd"):
        RerunLogger(tmp_path / "x.txt")
    with pytest.raises(ValueError, match="not both"):
        RerunLogger(tmp_path / "x.rrd", recording=rr.RecordingStream("t"))
    with pytest.raises(ValueError, match="trail_length"):
        RerunLogger(None, trail_length=1)
    lg = RerunLogger(None)
    with pytest.raises(ValueError, match="step"):
        lg.log_step(-1, moving_frame(0))
    with pytest.raises(ValueError, match="neighbor_shares"):
        lg.log_attribution(0, "a", (0, 0), np.zeros((2, 2)), [0.5], ["f"], [1.0], "")
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        lg.log_attribution(0, "a", (0, 0), np.zeros((1, 2)), [1.5], ["f"], [1.0], "")
    with pytest.raises(ValueError, match="feature_names"):
        lg.log_attribution(0, "a", (0, 0), np.zeros((1, 2)), [0.5], ["f", "g"], [1.0], "")
    with pytest.raises(ValueError, match="action"):
        lg.log_step(0, moving_frame(0), {"a": {"action": [np.nan]}})
    with pytest.raises(ValueError, match="action_names"):
        lg.log_step(0, moving_frame(0), {"a": {"action": [1.0], "action_names": ["x", "y"]}})
    lg.close()


def test_polygon_scanlines_fill_area():
    square = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 4.0], [0.0, 4.0]])
    rows = polygon_scanlines(square, 0.5)
    assert rows.shape == (8, 2, 2)
    np.testing.assert_allclose(rows[:, 0, 0], 0.0)
    np.testing.assert_allclose(rows[:, 1, 0], 10.0)
    # an L shape: rows through the notch are split in two
    ell = np.array([[0, 0], [10, 0], [10, 10], [6, 10], [6, 4], [4, 4], [4, 10], [0, 10.0]])
    rows = polygon_scanlines(ell, 1.0)
    lengths = rows[:, 1, 0] - rows[:, 0, 0]
    assert lengths.sum() * 1.0 == pytest.approx(100 - 12, abs=1e-9)
    with pytest.raises(ValueError, match="spacing"):
        polygon_scanlines(square, 0.0)


def test_share_colors():
    c = share_colors(np.array([0.0, 1.0, np.nan, 0.25]), alpha=np.array([10, 20, 30, 40]))
    assert c.dtype == np.uint8 and c.shape == (4, 4)
    assert tuple(c[0]) == (255, 230, 0, 10) and tuple(c[1]) == (255, 0, 0, 20)
    assert tuple(c[2, :3]) == (255, 230, 0)
    assert tuple(c[3]) == (255, 115, 0, 40)  # half way to SHARE_FULL_SCALE = 0.5
    t = tint_colors(np.array([0.0, 0.5, 2.0]))
    assert tuple(t[1]) == tuple(t[2]) == (255, 0, 0)  # full strength from SHARE_FULL_SCALE on
    assert t[0, 0] < 255 and t.dtype == np.uint8  # weak shares stay close to the road colour


def test_vehicle_trails_split_at_jumps_and_keep_current_cars():
    # vehicle 1 drives +1 m per step, then its id is reused far away (a respawn)
    ids = np.array([1, 2, 1, 2, 1, 2, 1], dtype=np.int64)
    xy = np.array([[0, 0], [5, 5], [1, 0], [5, 6], [2, 0], [5, 7], [100, 0]], dtype=float)
    got_ids, strips = vehicle_trails(ids, xy, np.array([1, 2]), max_jump=15.0)
    assert got_ids.tolist() == [2]  # vehicle 1's new trail has one point only
    np.testing.assert_array_equal(strips[0], [[5, 5], [5, 6], [5, 7]])
    got_ids, strips = vehicle_trails(ids[:-1], xy[:-1], np.array([1]), max_jump=15.0)
    assert got_ids.tolist() == [1]
    np.testing.assert_array_equal(strips[0], [[0, 0], [1, 0], [2, 0]])
    got_ids, strips = vehicle_trails(ids[:0], xy[:0], np.array([1]), max_jump=15.0)
    assert got_ids.size == 0 and strips == []


def test_log_message_and_reset_trails(tmp_path):
    path = tmp_path / "m.rrd"
    with RerunLogger(path) as lg:
        lg.log_step(0, moving_frame(0))
        lg.log_step(1, moving_frame(1))
        lg.reset_trails()
        lg.log_message(2, "episode 1 starts")
        lg.log_step(2, moving_frame(2))
    rows = read_rows(path)
    trails = [r["LineStrips2D:strips"] for _, r in rows["/world/vehicles/trails"]]
    assert [len(t) for t in trails] == [0, 5, 0]
    assert rows["/world/events/log"][0][1]["TextLog:text"] == ["episode 1 starts"]


def test_series_are_flushed_in_columns(tmp_path):
    path = tmp_path / "s.rrd"
    with RerunLogger(path, series_flush_steps=3) as lg:
        for t in range(7):
            lg.log_step(t, moving_frame(t), {"learned_0": {"speed": float(t), "reward": -t}})
    rows = read_rows(path)
    assert [(s, r["Scalars:scalars"][0]) for s, r in rows["/agents/learned_0/speed"]] == [
        (t, float(t)) for t in range(7)
    ]
    assert len(rows["/agents/learned_0/reward/total"]) == 7
    with pytest.raises(ValueError, match="series_flush_steps"):
        RerunLogger(None, series_flush_steps=0)


def test_exception_before_any_step_leaves_no_file(tmp_path, intersection_drawing):
    path = tmp_path / "fail.rrd"
    with pytest.raises(KeyError), RerunLogger(path) as lg:
        lg.log_road(intersection_drawing)
        raise KeyError("boom")
    assert list(tmp_path.iterdir()) == []
    # after a logged step, a crash (or Ctrl-C) keeps what was recorded, beside the path: an
    # earlier complete recording there is not replaced by the partial one
    with RerunLogger(path) as lg:
        for t in range(3):
            lg.log_step(t, moving_frame(t))
    with pytest.raises(KeyboardInterrupt), RerunLogger(path) as lg:
        lg.log_step(0, moving_frame(0))
        raise KeyboardInterrupt
    assert lg.partial_path == tmp_path / "fail.partial.rrd"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fail.partial.rrd", "fail.rrd"]
    assert len(read_rows(path)["/world/vehicles/learned"]) == 3
    assert len(read_rows(lg.partial_path)["/world/vehicles/learned"]) == 1


def test_unwritable_path_is_an_os_error_naming_it():
    # /proc takes no new files (root or not); rerun's own error is a RuntimeError
    with pytest.raises(OSError, match="cannot write the recording '/proc/mazone_test.rrd'"):
        RerunLogger("/proc/mazone_test.rrd")


def test_a_folder_as_the_path_is_refused_at_once_and_a_failed_move_keeps_the_file(tmp_path):
    """Found by an audit: a folder at the path showed only when the finished file was moved there
    (after the whole rollout), and the data stayed in a hidden temporary file nobody was told of."""
    from pathlib import Path

    folder = tmp_path / "run.rrd"
    folder.mkdir()
    with pytest.raises(IsADirectoryError, match="is a folder"):
        RerunLogger(folder)
    path = tmp_path / "late.rrd"
    lg = RerunLogger(path)
    path.mkdir()  # appears while the recording runs
    with pytest.raises(OSError, match="it is kept in") as info:
        lg.close()
    kept = Path(str(info.value).rsplit("it is kept in ", 1)[1].strip("'"))
    assert kept.name.endswith(".tmp") and kept.stat().st_size > 0


def test_a_failed_partial_move_leaves_the_blocks_exception_and_warns(tmp_path):
    """A ``with`` block that raises after steps were logged: the partial recording goes beside
    the path; when even that move fails, the block's own exception propagates and a warning says
    where the data is kept (before, the OSError replaced the block's exception)."""
    path = tmp_path / "late.rrd"
    with pytest.warns(RuntimeWarning, match="it is kept in") as caught:
        with pytest.raises(KeyError, match="boom"), RerunLogger(path) as lg:
            lg.log_step(0, moving_frame(0))
            lg.partial_path.mkdir()  # the partial file's place is taken meanwhile
            raise KeyError("boom")
    kept = str(caught[0].message).rsplit("it is kept in ", 1)[1].strip("'")
    assert kept.endswith(".tmp") and len(read_rows(kept)["/world/vehicles/learned"]) == 1
