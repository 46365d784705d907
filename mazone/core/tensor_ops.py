"""Small tensor helpers of the engine's batched code: float masks, first-minimum, flat lookups.

CPU kernels write and combine float32 0 / 1 masks much faster than bool ones, so the pair code
keeps its masks as floats (``*`` is and, ``maximum`` or, ``1 - m`` not, ``amax`` any).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

INF = 1e6
"""Distance [m] (and hold point) that stands for "none": no leader, no stop line."""

TAKE_MIN_NUMEL = 4096
"""Lookups of at least this many int64 indices go through ``index_select`` in :func:`take`
(faster on CPU for the engine's ``[W, V, K]`` lookups); smaller ones stay one ``torch.take``."""


def fmask(
    op: Callable[..., torch.Tensor], a: torch.Tensor | float, b: torch.Tensor | float, like: torch.Tensor
) -> torch.Tensor:
    """The comparison ``op(a, b)`` (``torch.gt``, ``torch.lt``, ...) as a float32 0 / 1 tensor of
    ``like``'s shape (the broadcast shape): a comparison that writes float32 directly is cheaper on
    CPU than one that writes bool and a cast."""
    return op(a, b, out=torch.empty(like.shape, dtype=torch.float32, device=like.device))


def as_float(mask: torch.Tensor) -> torch.Tensor:
    """A bool mask as float32 0 / 1, through its bytes (a cheaper cast on CPU than from bool)."""
    if mask.dtype != torch.bool:
        return mask
    return mask.view(torch.uint8).to(torch.float32)


def any_along(mask: torch.Tensor, dim: int) -> torch.Tensor:
    """``mask.any(dim)`` for a bool mask, as the ``amax`` of its bytes (cheaper on CPU)."""
    return mask.view(torch.uint8).amax(dim).view(torch.bool)


def amin_first(x: torch.Tensor, dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``torch.min(x, dim)`` (value and the first index of the minimum) for nan-free ``x``, through
    ``amin`` and an equality mask weighted by descending ranks (cheaper on CPU than ``min``
    with indices)."""
    m = x.amin(dim, keepdim=True)
    n = x.shape[dim]
    d = dim % x.dim()
    shape = [1] * x.dim()
    shape[d] = n
    w = torch.arange(n, 0, -1, dtype=torch.float32, device=x.device).view(shape)
    first = n - (fmask(torch.eq, x, m, x) * w).amax(dim).long()
    return m.squeeze(d), first


def take(table: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``torch.take(table, index)`` (``table`` read as flat); large lookups and int32 indices go
    through ``index_select`` (the same values)."""
    if index.numel() < TAKE_MIN_NUMEL and index.dtype == torch.int64:
        return torch.take(table, index)
    return table.reshape(-1).index_select(0, index.reshape(-1)).view(index.shape)


def not_zero(x: torch.Tensor, eps: float = 1e-2) -> torch.Tensor:
    """highway-env's ``utils.not_zero``: keep the sign, bound the magnitude away from zero."""
    return torch.where(x.abs() > eps, x, torch.where(x >= 0, torch.full_like(x, eps), torch.full_like(x, -eps)))


MATERIALIZE_MIN_NUMEL = 1024
"""The smallest tensor :func:`materialize` computes into a buffer: below it, recomputing the
producer at every reader costs less than the opaque call (shapes are fixed inside a compiled
graph, so this is decided when the graph is traced)."""


def materialize(x: torch.Tensor) -> torch.Tensor:
    """``x`` computed once into a buffer of its own inside a compiled graph, where it has at least
    :data:`MATERIALIZE_MIN_NUMEL` elements. Inductor inlines a pointwise producer into every
    reader: a per-car ``cos(heading)`` gathered at every neighbour would be recomputed for each
    pair. It cannot inline through an opaque operator (:func:`_materialized`), so ``x`` is computed
    once (at the cost of one call and a copy). Eager code has no use for it."""
    return _materialized(x) if x.numel() >= MATERIALIZE_MIN_NUMEL else x


@torch.library.custom_op("mazone::materialize", mutates_args=())
def _materialized(x: torch.Tensor) -> torch.Tensor:
    """A copy of ``x`` (an operator the compiler cannot see into)."""
    return x.clone()


@_materialized.register_fake
def _materialized_fake(x: torch.Tensor) -> torch.Tensor:
    return torch.empty_like(x)
