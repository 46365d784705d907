"""The native pair kernels (``pairs.cpp``) behind :class:`mazone.accel.base.PairOps`, built on
first use.

``pairs.cpp`` computes the reference's values (:mod:`mazone.accel.reference`) with the same float32
operations in the same order (bit for bit), in one vectorized pass over the pairs with every
intermediate in registers, as four torch operators (``torch.ops.mazone_native.path_leader`` /
``row_pairs`` / ``brake_pairs`` / ``collide_pairs``) that eager and compiled engines both call
(inductor calls them as external kernels).

The library is compiled with the C++ compiler inductor uses too (``$CXX``, else ``g++``), against
the installed torch, for this machine's CPU (``-march=native``), once: it is cached under
``$MAZONE_CACHE_DIR`` (default ``~/.cache/mazone``), keyed by the source, torch's version, the
compiler, the flags and the CPU's feature flags, and written atomically (a temporary file renamed
into place), so concurrent processes never load a partial file. Without a working compiler, on a
non-CPU device, or with ``MAZONE_NATIVE=0``, :func:`available` is False and the engine runs the
reference (the same decisions).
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

from mazone.accel.base import BrakeCars, CarBoxes, YieldCars
from mazone.accel.reference import ReferencePairOps
from mazone.core.geometry.conflicts import ConflictTable
from mazone.core.geometry.road import RouteSet
from mazone.core.neighbors import Neighbors, lane_coordinates
from mazone.core.state import VehicleState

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
select, which vectorizes the loops; no value changes); ``-fopenmp`` honours the ``omp simd``
loops (threads come from ``at::parallel_for``, torch's own)."""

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


def _pairs(idx: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``[K, W, V]`` pairs as the kernels take them: ``(idx [K, N], valid [K, N])``, ``N = W * V``."""
    k_n = idx.shape[0]
    return idx.reshape(k_n, -1).contiguous(), valid.reshape(k_n, -1).contiguous()


def _flat(*tensors: torch.Tensor) -> list[torch.Tensor]:
    """Per-car ``[W, V]`` tensors as the kernels take them (``[N]``, contiguous)."""
    return [t.reshape(-1).contiguous() for t in tensors]


class NativePairOps(ReferencePairOps):
    """:class:`mazone.accel.base.PairOps` through the kernels (CPU tensors; :func:`available`
    must be True). The right of way's leaders to follow have no kernel: the reference's."""

    def _path_leader(self, st: VehicleState, routes: RouteSet, nb: Neighbors) -> tuple[torch.Tensor, torch.Tensor]:
        w_n, v_n = st.s.shape
        lane, local, lane_p, local_p = lane_coordinates(st, routes)
        per_car = _flat(lane, local, lane_p, local_p, st.prev_route != st.route, st.route, st.route, st.s, st.length)
        d_front, k_front = torch.ops.mazone_native.path_leader(
            *_pairs(nb.idx, nb.valid), *per_car, routes.lane_offset, routes.shared_until, v_n
        )
        return d_front.view(w_n, v_n), k_front.view(w_n, v_n)

    def _yield_pairs(
        self, nb: Neighbors, cars: YieldCars, conf: ConflictTable, gap_margin: float, yield_horizon: float
    ) -> tuple[torch.Tensor, torch.Tensor]:
        w_n, v_n = cars.s.shape
        c = cars
        yields, zone = torch.ops.mazone_native.row_pairs(
            *_pairs(nb.idx, nb.valid),
            *_flat(c.route, c.s, c.half, c.v_go, c.v_fast, c.v_slow, c.d_front, c.wait),
            *_flat(c.vid, c.waiting, c.committed, c.can_stop),
            conf.exists,
            conf.s_in,
            conf.s_out,
            conf.tie,
            conf.b_has_priority,
            v_n,
            float(gap_margin),
            float(yield_horizon),
        )
        return yields.view(w_n, v_n), zone.view(w_n, v_n)

    def _brake_pairs(
        self, nb: Neighbors, cars: BrakeCars, conflicts: torch.Tensor | None, margin: float, horizon: float
    ) -> torch.Tensor:
        w_n, v_n = cars.x.shape
        c = cars
        exists = conflicts if conflicts is not None else torch.zeros((1, 1), dtype=torch.bool, device=c.x.device)
        out = torch.ops.mazone_native.brake_pairs(
            *_pairs(nb.idx, nb.valid),
            *_flat(c.x, c.y, c.c, c.s, c.speed, c.v_self, c.width, c.radius, c.half_l, c.half_w, c.route, c.yielding),
            exists,
            v_n,
            float(margin),
            float(horizon),
            conflicts is not None,
        )
        return out.view(w_n, v_n)

    def _collisions(self, boxes: CarBoxes, idx: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        _, w_n, v_n = idx.shape
        b = boxes
        hit = torch.ops.mazone_native.collide_pairs(
            *_pairs(idx, valid), *_flat(b.x, b.y, torch.cos(b.heading), torch.sin(b.heading), b.length, b.width), v_n
        )
        return hit.view(w_n, v_n)
