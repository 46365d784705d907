"""Native pair kernels of the scripted controller and the collision test (``pairs.cpp``), built
on first use.

The path leader, the right of way, the emergency brake and the collision test look at every car's
``K`` control neighbours: at 1,024 worlds that is 204,800 pairs, up to about 150 operations each;
the right of way and the brake alone were a quarter of a step in torch (one ``[K, W, V]`` tensor per
intermediate) and a fifth compiled (inductor's fused loop over the pairs is scalar and its
indirect loads do not vectorize). ``pairs.cpp`` computes the same values, with the same float32
operations in the same order (bit for bit: the tests compare them with the torch code on engine
states and whole rollouts), in one vectorized pass over the pairs, as four torch operators
(``torch.ops.mazone_native.path_leader`` / ``row_pairs`` / ``brake_pairs`` / ``collide_pairs``)
that eager and compiled engines both call (inductor calls them as external kernels).

The library is compiled with the C++ compiler inductor uses too (``$CXX``, else ``g++``), against
the installed torch, for this machine's CPU (``-march=native``), once: it is cached under
``$MAZONE_CACHE_DIR`` (default ``~/.cache/mazone``), keyed by the source, torch's version, the
compiler, the flags and the CPU's feature flags, and written atomically (a temporary file renamed
into place), so concurrent processes never load a partial file. Without a working compiler, on a
non-CPU device, or with ``MAZONE_NATIVE=0``, the engine runs the torch code (the same decisions).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import torch

SOURCE = Path(__file__).with_name("pairs.cpp")
FLAGS = [
    "-O3",
    "-std=c++17",
    "-fPIC",
    "-shared",
    "-fopenmp",
    "-ffp-contract=off",
    "-fno-trapping-math",
    "-march=native",
    "-mprefer-vector-width=512",
    "-w",
]
"""Compiler flags: no ``-ffast-math`` and no contraction into fused multiply-adds, so every
operation rounds as torch's does (``-fno-trapping-math`` only lets gcc evaluate both sides of a
select, which vectorizes the loops; no value changes); ``-fopenmp-simd`` honours the ``omp simd`` loops without an
OpenMP runtime (threads come from ``at::parallel_for``, torch's own)."""

_lock = threading.Lock()
_state: dict[str, object] = {}


def cache_dir() -> Path:
    """Where built libraries are kept (``$MAZONE_CACHE_DIR``, else ``$XDG_CACHE_HOME/mazone`` or
    ``~/.cache/mazone``)."""
    env = os.environ.get("MAZONE_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "mazone"


def _cpu_flags() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith(("flags", "Features")):
                    return line.strip()
    except OSError:
        pass
    import platform

    return platform.processor() or platform.machine()


def _compiler() -> str | None:
    cxx = os.environ.get("CXX", "g++")
    return shutil.which(cxx)


def _build(cxx: str) -> Path:
    from torch.utils import cpp_extension

    version = subprocess.run([cxx, "--version"], capture_output=True, text=True, timeout=60).stdout
    abi = int(torch._C._GLIBCXX_USE_CXX11_ABI)
    flags = [*FLAGS, f"-D_GLIBCXX_USE_CXX11_ABI={abi}"]
    src = SOURCE.read_bytes()
    key = hashlib.sha256(
        b"\0".join([src, torch.__version__.encode(), version.encode(), " ".join(flags).encode(), _cpu_flags().encode()])
    ).hexdigest()[:20]
    out_dir = cache_dir() / "native"
    target = out_dir / f"pairs_{key}.so"
    if target.exists():
        return target
    out_dir.mkdir(parents=True, exist_ok=True)
    includes = [f"-I{p}" for p in cpp_extension.include_paths()]
    libs = []
    for p in cpp_extension.library_paths():
        libs += [f"-L{p}", f"-Wl,-rpath,{p}"]
    fd, tmp = tempfile.mkstemp(prefix=".pairs_", suffix=".so", dir=out_dir)
    os.close(fd)
    try:
        cmd = [cxx, *flags, *includes, str(SOURCE), "-o", tmp, *libs, "-lc10", "-ltorch_cpu"]
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        if res.returncode != 0:
            raise RuntimeError(f"{cxx} failed ({res.returncode}): {res.stderr.strip()[-2000:]}")
        os.chmod(tmp, 0o755)
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return target


def _register_fakes() -> None:
    """Shapes for torch.compile (the operators are opaque to inductor: it calls them as they are)."""

    @torch.library.register_fake("mazone_native::row_pairs")
    def _row_fake(idx, valid, route, s, *args):  # noqa: ANN001, ANN202
        n = idx.shape[1]
        return s.new_empty(n, dtype=torch.bool), s.new_empty(n)

    @torch.library.register_fake("mazone_native::brake_pairs")
    def _brake_fake(idx, valid, x, *args):  # noqa: ANN001, ANN202
        return x.new_empty(idx.shape[1], dtype=torch.bool)

    @torch.library.register_fake("mazone_native::path_leader")
    def _leader_fake(idx, valid, lane, local, *args):  # noqa: ANN001, ANN202
        n = idx.shape[1]
        return local.new_empty(n), lane.new_empty(n)

    @torch.library.register_fake("mazone_native::collide_pairs")
    def _collide_fake(idx, valid, x, *args):  # noqa: ANN001, ANN202
        return x.new_empty(idx.shape[1], dtype=torch.bool)


def available() -> bool:
    """Whether the native kernels are loaded (built on the first call; False, with the reason in
    :func:`reason`, when they cannot be: then the engine's torch code runs)."""
    with _lock:
        if "ok" in _state:
            return bool(_state["ok"])
        ok, why = False, ""
        if os.environ.get("MAZONE_NATIVE", "1").strip().lower() in ("0", "false", "no", "off"):
            why = "disabled by MAZONE_NATIVE"
        elif not sys.platform.startswith("linux"):
            why = f"not built on {sys.platform}"
        else:
            cxx = _compiler()
            if cxx is None:
                why = "no C++ compiler ($CXX or g++) on PATH"
            else:
                try:
                    torch.ops.load_library(str(_build(cxx)))
                    _register_fakes()
                    ok = True
                except Exception as exc:  # noqa: BLE001 - any build or load failure falls back to torch
                    why = f"{type(exc).__name__}: {exc}"
        _state["ok"], _state["why"] = ok, why
        return ok


def reason() -> str:
    """Why :func:`available` is False (empty when the kernels are loaded)."""
    available()
    return str(_state.get("why", ""))


def usable(x: torch.Tensor) -> bool:
    """The native kernels can take this engine's tensors (CPU, and the library loaded)."""
    return x.device.type == "cpu" and available()
