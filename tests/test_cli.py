"""The command line's entry points."""

import subprocess
import sys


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
