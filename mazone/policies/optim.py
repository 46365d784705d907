"""The optimizer of every training phase (PPO, DAgger, the behaviour-cloning anchor)."""

from __future__ import annotations

from collections.abc import Iterable

import torch


def adam(params: Iterable[torch.nn.Parameter], lr: float) -> torch.optim.Adam:
    """``torch.optim.Adam(params, lr)`` with torch's fused kernel (the same update rule; on CPU
    torch's default is a Python loop over the parameters: 1.19 against 0.27 ms a step for the
    intersection default's 57 actor and critic tensors, and a PPO iteration takes 27 steps with
    the anchor). Where the fused kernel is not available (a parameter's device or dtype), the
    default implementation."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except RuntimeError:
        return torch.optim.Adam(params, lr=lr)
