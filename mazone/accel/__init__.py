"""The accelerator boundary: one pair-operations interface (:class:`PairOps`), the torch reference
and the native kernels behind it, chosen once per engine by :func:`select_pair_ops`."""

from __future__ import annotations

import torch

from mazone.accel import native
from mazone.accel.base import BrakeCars, PairOps, YieldCars
from mazone.accel.reference import ReferencePairOps


def select_pair_ops(device: torch.device) -> PairOps:
    """The native kernels on the CPU when they build (and ``MAZONE_NATIVE`` is not 0), else the
    torch reference (the same decisions; :func:`mazone.accel.native.reason` says why)."""
    if device.type == "cpu" and native.available():
        return native.NativePairOps()
    return ReferencePairOps()


__all__ = ["BrakeCars", "PairOps", "ReferencePairOps", "YieldCars", "select_pair_ops"]
