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
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as fh:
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
