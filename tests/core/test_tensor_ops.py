"""Tensor helpers (:mod:`mazone.core.tensor_ops`): the float masks' values, the first minimum, and
``materialize`` (a copy eagerly, one buffer of its own in a compiled graph)."""

import torch

from mazone.core.tensor_ops import MATERIALIZE_MIN_NUMEL, _materialized, amin_first, any_along, as_float, materialize


def test_masks_and_first_minimum_are_the_plain_torch_values():
    gen = torch.Generator().manual_seed(0)
    mask = torch.rand(4, 5, 6, generator=gen) < 0.4
    assert torch.equal(as_float(mask), mask.float())
    for dim in (0, 1, -1):
        assert torch.equal(any_along(mask, dim), mask.any(dim))
    x = torch.randint(0, 3, (4, 5, 6), generator=gen).float()  # many ties
    for dim in (0, -1):
        value, first = amin_first(x, dim)
        want = torch.min(x, dim)
        assert torch.equal(value, want.values) and torch.equal(first, want.indices)


def test_materialize_is_a_copy_and_compiles_into_a_buffer_of_its_own():
    """Large tensors go through the opaque copy (a buffer of their own in a compiled graph);
    small ones stay as they are (inlined into their readers)."""
    from torch._inductor.utils import run_and_get_code

    from mazone.core.compile import compile_fn

    x = torch.randn(64, 16)
    y = materialize(x)
    assert torch.equal(y, x) and y.data_ptr() != x.data_ptr()
    torch.library.opcheck(_materialized, (x,))
    small = torch.randn(MATERIALIZE_MIN_NUMEL - 1)
    assert materialize(small) is small
    index = torch.randint(0, x.numel(), (x.numel(), 8), generator=torch.Generator().manual_seed(0))

    def pairs(a: torch.Tensor, i: torch.Tensor) -> torch.Tensor:
        return materialize(torch.cos(a)).reshape(-1)[i]

    out, code = run_and_get_code(compile_fn(pairs), x, index)
    torch.testing.assert_close(out, torch.cos(x).reshape(-1)[index])
    assert "mazone.materialize" in "".join(code)
