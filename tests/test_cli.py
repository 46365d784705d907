"""The command line's entry points."""

import subprocess
import sys

import pytest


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
