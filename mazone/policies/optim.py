"""The optimizer of every training phase (PPO, DAgger, the behaviour-cloning anchor)."""

from __future__ import annotations

from collections.abc import Iterable

import torch


def fused_supported(params: list[torch.Tensor]) -> bool:
    """Whether torch's fused Adam kernel takes every parameter (floating point, on a device it
    has the kernel for; torch checks this only at the first ``step``)."""
    from torch.optim import optimizer as optim_mod

    get = getattr(optim_mod, "_get_fused_kernels_supported_devices", None)
    devices = get() if get is not None else ["cuda"]
    devices = [*devices, "cpu"] if "cpu" not in devices else devices  # CPU: torch >= 2.4
    return bool(params) and all(p.is_floating_point() and p.device.type in devices for p in params)


def adam(params: Iterable[torch.nn.Parameter], lr: float) -> torch.optim.Adam:
    """``torch.optim.Adam(params, lr)`` with torch's fused kernel (the same update rule, to float
    rounding; on CPU torch's default is a Python loop over the parameters, slow for the many
    small tensors of these networks), or torch's default where the kernel does not take the
    parameters (:func:`fused_supported`).

    A checkpoint's optimizer state brings its own ``fused`` flag along (``load_state_dict``
    restores the parameter groups): a run saved before the fused kernel continues with the
    default implementation, exactly as it would have."""
    params = list(params)
    if fused_supported(params):
        return torch.optim.Adam(params, lr=lr, fused=True)
    return torch.optim.Adam(params, lr=lr)


def fuse_rsl_optimizer(optimizer: torch.optim.Optimizer) -> torch.optim.Optimizer:
    """rsl-rl's PPO optimizer rebuilt by :func:`adam` (its parameters in its order, its learning
    rate) when it is what rsl-rl 5.5 builds for ``optimizer="adam"``: a fresh ``torch.optim.Adam``
    with one parameter group and torch's other defaults. Anything else (another optimizer or
    settings of a later rsl-rl) is returned unchanged."""
    defaults = torch.optim.Adam([torch.zeros(1, requires_grad=True)]).defaults
    same = all(optimizer.defaults.get(k) == v for k, v in defaults.items() if k not in ("lr", "fused", "foreach"))
    if type(optimizer) is not torch.optim.Adam or len(optimizer.param_groups) != 1 or optimizer.state or not same:
        return optimizer
    group = optimizer.param_groups[0]
    return adam(group["params"], group["lr"])
