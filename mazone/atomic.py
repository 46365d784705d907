"""Atomic file writes: a temporary file in the same folder, flushed to disk, then ``os.replace``.

A reader never sees a partly written file, and an interrupted write leaves the previous file
intact. Every file mazone writes for a user (checkpoints, run configs and histories, reports)
goes through :func:`write_atomic`.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO


def write_atomic(path: str | Path, write: Callable[[BinaryIO], None]) -> Path:
    """Call ``write(fh)`` on a temporary file beside ``path`` (the folder is created if needed),
    fsync it, give it the usual permissions (``mkstemp`` makes ``0600``; the umask applies) and
    move it to ``path``. On any error the temporary file is removed and ``path`` is untouched."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            try:
                os.fchmod(fh.fileno(), 0o666 & ~_umask())
            except OSError:  # a file system without modes (some network mounts): keep mkstemp's
                pass
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_bytes_atomic(path: str | Path, data: bytes | str) -> Path:
    """:func:`write_atomic` of ``data`` (``str``: UTF-8)."""
    payload = data.encode("utf-8") if isinstance(data, str) else data
    return write_atomic(path, lambda fh: fh.write(payload))


def _umask() -> int:
    """The process's umask, read from ``/proc/self/status`` where there is one (setting it to read
    it, the portable way, changes it for every thread for a moment)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask
