"""Every file mazone writes for a user goes through one atomic writer (mazone.atomic)."""

import os
import stat

import pytest

from mazone.atomic import write_atomic, write_bytes_atomic


def test_atomic_write_keeps_the_old_file_on_error_and_uses_the_umask(tmp_path):
    path = tmp_path / "sub" / "history.json"
    write_bytes_atomic(path, "old")
    old = os.umask(0o022)
    try:
        write_bytes_atomic(path, "new")
    finally:
        os.umask(old)
    assert path.read_text() == "new"
    # An audit found config.toml / history.json written 0600 (mkstemp's mode), unlike checkpoints.
    assert stat.S_IMODE(path.stat().st_mode) == 0o644

    def fail(fh):
        fh.write(b"partial")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_atomic(path, fail)
    assert path.read_text() == "new" and sorted(p.name for p in path.parent.iterdir()) == ["history.json"]
