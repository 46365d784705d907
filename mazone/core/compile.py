"""torch.compile for the engine (the ``compile`` key): inductor with fixed options, the recompile
limits compiled engines need, and the error a machine that cannot compile gets."""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar, cast

import torch

F = TypeVar("F", bound=Callable[..., object])
"""A function compiled in place of itself (same signature)."""

COMPILE_OPTIONS = {"cpp.simdlen": 1, "size_asserts": False}
"""Inductor options of the ``compile`` key. Scalar C++ loops: for the small batches compile is
for, the vectorized build is no faster, and inductor's vectorized casts of bool masks (the byte
views of :func:`mazone.core.tensor_ops.as_float`) do not compile. No size asserts in the
generated code: dynamo's guards already check every input's shape and strides (``dynamic=False``)."""


class CompileError(RuntimeError):
    """``compile=True`` and torch.compile could not build the engine (e.g. no C++ compiler)."""


def is_compile_failure(exc: BaseException) -> bool:
    """Whether ``exc`` comes from dynamo / inductor building a graph (not from the engine's code)."""
    import torch._dynamo.exc as dynamo_exc

    kinds: tuple[type, ...] = (dynamo_exc.BackendCompilerFailed,)
    try:
        from torch._inductor.exc import InductorError

        kinds += (InductorError,)
    except ImportError:  # pragma: no cover (older torch)
        pass
    return isinstance(exc, kinds)


def _inductor_backend(gm: torch.fx.GraphModule, example_inputs: list[torch.Tensor]) -> Callable[..., object]:
    """Inductor with :data:`COMPILE_OPTIONS` (one module-level function: dynamo reuses compiled
    graphs across engines only for the same backend object)."""
    from torch._inductor.compile_fx import compile_fx

    return compile_fx(gm, example_inputs, config_patches=COMPILE_OPTIONS)


RECOMPILE_LIMIT = 64
"""Dynamo's per-function graph limit while compiled engines exist (its default is 8). The engine's
functions are shared code: every compiled engine of a process with other shapes (``num_worlds``,
``num_learned``) or constants (reward weights, controller parameters) adds one graph to each, and
past the limit dynamo silently runs the function eagerly. Building a compiled engine raises
``torch._dynamo.config.recompile_limit`` to at least this (and the accumulated limit to 16 times it)."""


def raise_recompile_limits() -> None:
    """:data:`RECOMPILE_LIMIT` (never lowers a limit the user set higher)."""
    import torch._dynamo.config as dynamo_config

    # torch before 2.7 names them cache_size_limit / accumulated_cache_size_limit.
    for name, old, limit in (
        ("recompile_limit", "cache_size_limit", RECOMPILE_LIMIT),
        ("accumulated_recompile_limit", "accumulated_cache_size_limit", 16 * RECOMPILE_LIMIT),
    ):
        key = name if hasattr(dynamo_config, name) else old
        setattr(dynamo_config, key, max(getattr(dynamo_config, key), limit))


def compile_fn(fn: F) -> F:
    """``torch.compile(fn)`` with inductor and :data:`COMPILE_OPTIONS` (fixed shapes). The options
    are applied while compiling only: passed as ``options=``, dynamo patches inductor's config
    around every call of the compiled function (several calls per step)."""
    return cast(F, torch.compile(fn, dynamic=False, backend=_inductor_backend))
