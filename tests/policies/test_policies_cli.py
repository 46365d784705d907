"""``mazone train`` and ``mazone eval`` (:mod:`mazone.policies.cli`) on the real engine."""

import json

import pytest
import torch

from mazone.cli import main as cli_main

torch.set_num_threads(1)


def test_eval_cli_json_for_scripted(capsys):
    code = cli_main(
        [
            "eval",
            "--checkpoint",
            "scripted",
            "--scenario",
            "intersection",
            "--episodes",
            "4",
            "--num-learned",
            "2",
            "--json",
            "--env",
            "max_steps=40",
        ]
    )
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    for key in (
        "episodes",
        "success_rate",
        "collision_rate",
        "off_road_rate",
        "timeout_rate",
        "mean_time_to_goal_s",
        "mean_speed_mps",
        "per_episode",
    ):
        assert key in out
    assert out["episodes"] == 4 and out["checkpoint"] == "scripted"
    assert {r["event"] for r in out["per_episode"]} <= {"arrived", "collision", "off_road", "timeout"}


def test_eval_cli_reports_bad_checkpoint(tmp_path, capsys):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    assert cli_main(["eval", "--checkpoint", str(bad), "--episodes", "1"]) == 2
    assert "could not be read safely" in capsys.readouterr().err


@pytest.mark.slow
def test_train_cli_and_resume_flags(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    argv = [
        "train",
        "--scenario",
        "intersection",
        "--out",
        str(out),
        "--iterations",
        "1",
        "--num-worlds",
        "2",
        "--num-learned",
        "2",
        "--num-steps-per-env",
        "4",
        "--num-mini-batches",
        "1",
        "--hidden-dim",
        "8",
        "--encoder-dim",
        "4",
        "--env",
        "max_steps=20",
        "--no-compile",  # (the compiled training engine: test_compiled_training_engine_resumes_exactly)
    ]
    assert cli_main(argv) == 0
    assert (out / "policy.pt").exists() and (out / "config.toml").exists()
    assert cli_main(argv) == 2  # the folder already holds a run
    assert "already holds a run" in capsys.readouterr().err
    assert cli_main(["train", "--out", str(out), "--resume", "--num-worlds", "4"]) == 2
    assert "only --iterations" in capsys.readouterr().err
    # --resume continues the stored run: a --scenario for another one is refused, not ignored
    assert cli_main(["train", "--out", str(out), "--resume", "--scenario", "highway"]) == 2
    assert "trains 'intersection'" in capsys.readouterr().err
    reads = []
    load = torch.load

    def counting_load(f, *args, **kwargs):
        reads.append(str(f))
        return load(f, *args, **kwargs)

    monkeypatch.setattr(torch, "load", counting_load)
    assert cli_main(["train", "--out", str(out), "--resume", "--iterations", "2"]) == 0
    assert reads.count(str(out / "last.pt")) == 1, reads  # read once (it holds every world's state)
    assert cli_main(["train", "--out", str(out), "--resume", "--iterations", "3", "--no-compile"]) == 0
