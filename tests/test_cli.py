"""The command line's entry points."""

import subprocess
import sys

import pytest

from mazone.scenarios.registry import scenario_names


@pytest.mark.slow
def test_python_dash_m_mazone_is_the_mazone_command():
    """``python -m mazone`` runs the same command line as the ``mazone`` script (exit codes too)."""
    ok = subprocess.run([sys.executable, "-m", "mazone", "--help"], capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0 and "{train,eval,record,explain,bench,demo}" in ok.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "mazone", "eval", "--checkpoint", "no-such-file.pt"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2 and "does not exist" in bad.stderr


@pytest.mark.slow
def test_demo_writes_its_recording(tmp_path, capsys):
    """``mazone demo`` (the README's main command) on a small budget: eval figures printed, a
    readable Rerun recording written."""
    from rerun.chunk import RrdReader

    from mazone import cli

    out = tmp_path / "demo.rrd"
    assert cli.main(["demo", "--episodes", "2", "--steps", "5", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "success" in printed and str(out) in printed
    paths = {chunk.entity_path for chunk in RrdReader(str(out)).store().stream()}
    assert "/world/vehicles/learned" in paths and any(p.startswith("/world/attribution") for p in paths)


def test_demo_checks_its_recording_path_before_the_evaluation(tmp_path, capsys):
    from mazone import cli

    (tmp_path / "d.rrd").mkdir()
    assert cli.main(["demo", "--out", str(tmp_path / "d.rrd")]) == 2
    err = capsys.readouterr()
    assert "is a folder" in err.err and "== mazone eval" not in err.out


@pytest.mark.parametrize("command", ["train", "bench", "eval"])
def test_threads_zero_is_a_usage_error_of_each_command(command, capsys, tmp_path):
    """An audit found train and bench exiting with 1 and no 'mazone X: error:' prefix."""
    from mazone import cli

    extra = {"eval": ["--checkpoint", "scripted"], "train": ["--out", str(tmp_path / "run")]}.get(command, [])
    assert cli.main([command, "--threads", "0", *extra]) == 2
    assert f"mazone {command}: error: --threads must be >= 1" in capsys.readouterr().err


@pytest.mark.slow
def test_sigterm_ends_a_recording_like_ctrl_c(tmp_path):
    """A kill (a scheduler's, `timeout`'s) runs the interrupt handling: --out untouched, no
    temporary files left beside it, exit status 130."""
    import signal
    import time

    out = tmp_path / "run.rrd"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mazone", "record", "--checkpoint", "scripted", "--scenario", "intersection",
         "--steps", "100000", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob(".*.tmp")) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)  # the recording has started once its temporary file exists
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err and not out.exists()
    assert not list(tmp_path.glob(".*.tmp"))


TINY_TRAINING = [
    "--iterations", "1", "--num-worlds", "2", "--num-learned", "2", "--num-steps-per-env", "4",
    "--num-mini-batches", "1", "--imitation-iterations", "0", "--imitation-anchor-updates", "0",
    "--validation-episodes", "0", "--no-compile", "--threads", "1",
]  # fmt: skip
"""``mazone train`` flags of a one-iteration run of a few samples."""


@pytest.mark.parametrize("scenario", scenario_names())
def test_every_registered_scenario_in_every_command(scenario, tmp_path, capsys):
    """The registry's scenarios are the ``--scenario`` choices of every command, and one short call
    of each works: train (one iteration), eval and record (``scripted`` and the trained policy),
    explain, bench (its engine figures) and demo."""
    import json

    from mazone import bench, cli

    run = tmp_path / "run"
    assert cli.main(["train", "--scenario", scenario, "--out", str(run), *TINY_TRAINING]) == 0
    policy = str(run / "policy.pt")
    for checkpoint in ("scripted", policy):
        args = ["--checkpoint", checkpoint, "--scenario", scenario, "--num-learned", "2", "--json"]
        assert cli.main(["eval", *args, "--episodes", "2", "--backend", "vector"]) == 0
        assert json.loads(capsys.readouterr().out.splitlines()[-1])["episodes"] == 2
    record = ["record", "--checkpoint", policy, "--scenario", scenario, "--steps", "3", "--num-learned", "2"]
    assert cli.main([*record, "--attributions", "--ig-steps", "2", "--out", str(tmp_path / "r.rrd")]) == 0
    explain = ["explain", "--checkpoint", policy, "--scenario", scenario, "--out", str(tmp_path / "report")]
    assert (
        cli.main([*explain, "--samples", "6", "--num-worlds", "2", "--every", "1", "--steps", "2", "--no-progress"])
        == 0
    )
    assert (tmp_path / "report" / "stats.json").is_file()
    demo = ["demo", "--scenario", scenario, "--episodes", "1", "--steps", "2", "--out", str(tmp_path / "d.rrd")]
    assert cli.main(demo) == 0
    assert bench.bench_vector(scenario, num_worlds=2, num_learned=2, steps=2)["agent_steps_per_s"] > 0
    assert bench.bench_pettingzoo(scenario, steps=2)["env_steps_per_s"] > 0
    parser = cli.build_parser()
    for command in ("train", "eval", "record", "explain", "bench", "demo"):
        sub = parser._subparsers._group_actions[0].choices[command]
        choices = next(a.choices for a in sub._actions if "--scenario" in a.option_strings)
        assert scenario in choices, command
