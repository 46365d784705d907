"""Neighbour search (:mod:`mazone.core.neighbors`): the compiled engine's selection network."""

import pytest
import torch


@pytest.mark.parametrize(("n", "k"), [(20, 10), (20, 8), (44, 10), (5, 5), (33, 1), (2, 1)])
def test_network_smallest_is_topk(n, k):
    """The compiled engine's neighbour selection (a sorting network on packed keys) gives topk's
    sorted values, with infinities and ties, and distinct exact indices."""
    from mazone.core.neighbors import network_smallest

    gen = torch.Generator().manual_seed(n * 100 + k)
    d2 = torch.rand(6, 7, n, generator=gen) * 100
    d2[torch.rand(6, 7, n, generator=gen) < 0.3] = float("inf")
    d2[..., -1] = d2[..., 0]  # a tie in every row
    d2[0] = float("inf")  # rows of empty slots only
    val, idx = network_smallest(d2, k)
    ref, _ = torch.topk(d2, k, dim=-1, largest=False, sorted=True)
    assert torch.equal(val, ref)
    assert torch.equal(d2.gather(-1, idx), val)
    assert idx.dtype == torch.int64 and bool((idx.sort(-1).values.diff(dim=-1) > 0).all())


@pytest.mark.parametrize("n", [3, 8, 12, 13])
def test_selection_network_selects_every_zero_one_input(n):
    """Zero-one principle: a comparator network sorts (here: puts the k smallest first, in order)
    every input iff it does so for every 0 / 1 input."""
    from mazone.core.neighbors import selection_network

    bits = torch.arange(2**n).unsqueeze(1).bitwise_right_shift(torch.arange(n)) & 1  # [2^n, n]
    for k in range(1, n + 1):
        cols = list(bits.unbind(1))
        for a, b, keep_min, keep_max in selection_network(n, k):
            lo, hi = cols[a], cols[b]
            cols[a], cols[b] = (torch.minimum(lo, hi) if keep_min else lo), (torch.maximum(lo, hi) if keep_max else hi)
        assert torch.equal(torch.stack(cols[:k], 1), bits.sort(1).values[:, :k]), k
