"""Checks of the engine's construction arguments (seed, device, number of worlds), shared by the
front-ends: each raises ``ValueError`` naming the value."""

from __future__ import annotations

import numbers

import torch

MAX_WORLDS = 2**20
"""The most worlds an engine holds (tens of GiB of state at the intersection's 20 slots): more is
a mistake (an allocator traceback otherwise)."""


def check_seed(seed: object, what: str = "seed") -> int | None:
    """``None`` or a non-negative integer below 2**63 (numpy integers too) as ``int``; else
    ``ValueError`` naming the value."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or not 0 <= int(seed) < 2**63:
        raise ValueError(f"{what} must be None or an integer in [0, 2**63) (got {seed!r})")
    return int(seed)


def resolve_device(device: str | torch.device) -> torch.device:
    """``torch.device(device)``; ``ValueError`` naming the value for an unknown or absent device
    (and for ``meta``, which holds no data)."""
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise ValueError(f"device must be a torch device such as 'cpu' or 'cuda' (got {device!r}): {exc}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r}: CUDA is not available on this machine (use 'cpu')")
    if dev.type == "meta":
        raise ValueError(f"device {device!r} holds no data: use 'cpu' or 'cuda'")
    if dev.type not in ("cpu", "cuda"):
        try:  # mps, xpu, ...: present in this build and on this machine?
            torch.empty(1, device=dev)
        except (RuntimeError, AssertionError, NotImplementedError):  # torch's text: a dispatcher dump
            raise ValueError(f"device {device!r} is not available in this torch build or here; use 'cpu'") from None
    return dev


def check_num_worlds(num_worlds: object) -> int:
    """An integer in ``[1, MAX_WORLDS]`` (numpy integers too) as ``int``; else ``ValueError``."""
    if isinstance(num_worlds, bool) or not isinstance(num_worlds, numbers.Integral) or num_worlds < 1:
        raise ValueError(f"num_worlds must be an integer >= 1 (got {num_worlds!r})")
    if int(num_worlds) > MAX_WORLDS:
        raise ValueError(f"num_worlds must be at most {MAX_WORLDS} (got {int(num_worlds)})")
    return int(num_worlds)
