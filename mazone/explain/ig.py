"""Batched Integrated Gradients (Sundararajan et al. 2017) for policy networks, in plain torch.

For an input ``x`` [F], a baseline ``x'`` [F] and a scalar model output ``f``::

    IG_i(x) = (x_i - x'_i) * integral_0^1 df(x' + a (x - x'))/dx_i da

The integral is a quadrature over ``steps`` points ``a_s`` with weights ``w_s``. The default rule
is Gauss-Legendre, exactly as captum's ``IntegratedGradients`` (``method="gausslegendre"``):
``a_s = (1 + t_s) / 2``, ``w_s = v_s / 2`` for the Legendre nodes ``t_s`` and weights ``v_s``. The
Riemann rules of captum (``riemann_left/right/middle/trapezoid``) are available too; the highway
paper used the trapezoid rule.

All samples x steps interpolation points of a chunk of ``batch_size`` samples go through the
network as one batch and one backward pass (gradients are taken w.r.t. the inputs only, never the
weights), so the cost is about two forward passes of ``N * steps`` rows.

The *convergence delta* of a sample is ``sum_i IG_i - (f(x) - f(x'))``; completeness says it is 0
for the exact integral, so ``|delta|`` measures the quadrature error.
:func:`integrated_gradients_refined` integrates again, with more points, the samples whose delta
is above a tolerance (a policy whose output swings along the path: the shipped intersection
policy needs several hundred points for some samples, where 50 suffice for most highway ones).

Policy outputs (:func:`policy_output_fn`): for a discrete policy the probability of each action
(softmax of the logits, with an optional boolean action mask whose ``False`` entries get
probability 0); for a continuous policy the action mean per action dimension.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import Literal

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "INTEGRATION_METHODS",
    "PRECISIONS",
    "integration_points",
    "integrated_gradients",
    "integrated_gradients_refined",
    "is_discrete_action_type",
    "policy_output_fn",
]

IntegrationMethod = Literal["gausslegendre", "riemann_trapezoid", "riemann_left", "riemann_right", "riemann_middle"]
INTEGRATION_METHODS: tuple[str, ...] = (
    "gausslegendre",
    "riemann_trapezoid",
    "riemann_left",
    "riemann_right",
    "riemann_middle",
)

#: Interpolation rows per network call when ``batch_size`` is not given (fits the CPU caches better
#: than larger calls; with a 256-wide hidden layer one activation is 12.5 MiB).
DEFAULT_ROWS_PER_CALL = 12800

#: Arithmetic of the interpolated forward/backward passes (see :func:`integrated_gradients`).
PRECISIONS: tuple[str, ...] = ("float32", "bfloat16")


@functools.lru_cache(maxsize=16)
def _legendre(steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [-1, 1]: numpy's ``leggauss`` (captum's) up to 256
    points; above, scipy's ``roots_legendre`` (the same to 1e-13; ``leggauss`` is cubic in the
    points: 7 s for the 3,200 of a refined sample, against 0.3 s)."""
    if steps <= 256:
        return np.polynomial.legendre.leggauss(steps)
    from scipy.special import roots_legendre

    nodes, weights = roots_legendre(steps)
    return np.asarray(nodes, dtype=np.float64), np.asarray(weights, dtype=np.float64)


def integration_points(steps: int, method: str = "gausslegendre") -> tuple[Tensor, Tensor]:
    """Quadrature nodes ``alphas`` in [0, 1] and weights (summing to 1) as float64 tensors [steps].

    The values are those of captum's ``approximation_parameters(method)``.
    """
    if method not in INTEGRATION_METHODS:
        raise ValueError(f"method must be one of {INTEGRATION_METHODS}, got {method!r}")
    min_steps = 1 if method == "gausslegendre" else 2
    if not isinstance(steps, int) or steps < min_steps:
        raise ValueError(f"steps must be an int >= {min_steps} for {method}, got {steps!r}")
    if method == "gausslegendre":
        nodes, weights = _legendre(steps)
        return torch.from_numpy(0.5 * (1.0 + nodes)), torch.from_numpy(0.5 * weights)
    weights = torch.full((steps,), 1.0 / steps, dtype=torch.float64)
    if method == "riemann_trapezoid":
        weights[0] /= 2
        weights[-1] /= 2
        alphas = torch.linspace(0.0, 1.0, steps, dtype=torch.float64)
    elif method == "riemann_left":
        alphas = torch.linspace(0.0, 1.0 - 1.0 / steps, steps, dtype=torch.float64)
    elif method == "riemann_middle":
        alphas = torch.linspace(0.5 / steps, 1.0 - 0.5 / steps, steps, dtype=torch.float64)
    else:
        alphas = torch.linspace(1.0 / steps, 1.0, steps, dtype=torch.float64)
    return alphas, weights


def _select(out: Tensor, target: int | Tensor | None, rows_per_sample: int) -> Tensor:
    """The output(s) IG explains: [M] for an int / per-sample target, else [M, O] (or [M])."""
    if target is None:
        return out
    if out.dim() != 2:
        raise ValueError(f"target needs f to return [M, O], got shape {tuple(out.shape)}")
    if isinstance(target, int):
        if not -out.shape[1] <= target < out.shape[1]:
            raise ValueError(f"target must be in [0, {out.shape[1]}), got {target}")
        return out[:, target]
    idx = target.repeat_interleave(rows_per_sample)
    return out.gather(1, idx[:, None]).squeeze(1)


def integrated_gradients(
    f: Callable[..., Tensor],
    x: Tensor,
    baseline: Tensor,
    steps: int = 50,
    target: int | Tensor | None = None,
    batch_size: int | None = None,
    method: str = "gausslegendre",
    extra_args: Sequence[Tensor] = (),
    progress: bool = False,
    precision: str = "float32",
) -> tuple[Tensor, Tensor]:
    """Integrated Gradients of ``f`` at every row of ``x``.

    Args:
        f: differentiable model, called as ``f(points [M, F], *extra_rows)`` and returning [M]
            or [M, O] (e.g. :func:`policy_output_fn`).
        x: inputs [N, F].
        baseline: [N, F] or [F] (broadcast to every sample), same units as ``x``.
        steps: quadrature points per sample (>= 1 for Gauss-Legendre, >= 2 for Riemann rules).
        target: which output to explain: ``None`` explains a scalar ``f`` ([M]) or every output
            column ([M, O] -> attributions [N, O, F]); an ``int`` picks one column; a LongTensor
            [N] picks one column per sample (e.g. the chosen action).
        batch_size: samples per network call (each call evaluates ``batch_size * steps`` rows);
            default: ``DEFAULT_ROWS_PER_CALL // steps``.
        method: quadrature rule, one of :data:`INTEGRATION_METHODS`.
        extra_args: per-sample tensors [N, ...] passed to ``f`` after the points (each row is
            repeated for the sample's interpolation points), e.g. an action mask.
        progress: show a tqdm progress bar over chunks.
        precision: ``"float32"`` (exact; matches captum) or ``"bfloat16"``: the network's
            matrix products run under ``torch.autocast`` in bfloat16 (faster on CPUs with
            AVX512-BF16, gradients to bfloat16 precision; the delta and the end-point outputs
            stay float32).

    Returns:
        ``(attributions, delta)``: attributions [N, F] (or [N, O, F] for ``target=None`` with a
        vector output) in ``f``-output units, and the convergence delta [N] (or [N, O]):
        ``attributions.sum(-1) - (f(x) - f(baseline))``.

    """
    if x.dim() != 2 or x.shape[0] < 1:
        raise ValueError(f"x must be [N >= 1, F], got shape {tuple(x.shape)}")
    if not x.is_floating_point():
        raise ValueError(f"x must be a floating-point tensor, got {x.dtype}")
    n, num_features = x.shape
    if baseline.dim() == 1:
        if baseline.shape[0] != num_features:
            raise ValueError(f"baseline must have {num_features} features, got {baseline.shape[0]}")
        baseline = baseline.to(x).expand(n, num_features)
    elif tuple(baseline.shape) != (n, num_features):
        raise ValueError(f"baseline must be [{num_features}] or [{n}, {num_features}], got {tuple(baseline.shape)}")
    baseline = baseline.to(x)
    if isinstance(target, Tensor):
        if target.shape != (n,):
            raise ValueError(f"target tensor must be [N={n}], got {tuple(target.shape)}")
        target = target.to(device=x.device, dtype=torch.long)
    for i, extra in enumerate(extra_args):
        if extra.shape[0] != n:
            raise ValueError(f"extra_args[{i}] must have {n} rows, got {extra.shape[0]}")
    alphas, weights = integration_points(steps, method)
    alphas = alphas.to(x)
    weights = weights.to(x)
    if batch_size is None:
        batch_size = max(1, DEFAULT_ROWS_PER_CALL // steps)
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    low_precision = precision == "bfloat16"

    attributions: list[Tensor] = []
    deltas: list[Tensor] = []
    scalar_output = True
    starts = range(0, n, batch_size)
    if progress:
        from tqdm.auto import tqdm

        starts = tqdm(starts, desc="integrated gradients", unit="chunk")
    for start in starts:
        stop = min(start + batch_size, n)
        b = stop - start
        xb, bb = x[start:stop].detach(), baseline[start:stop].detach()
        tb = target[start:stop] if isinstance(target, Tensor) else target
        extras = [e[start:stop] for e in extra_args]
        diff = xb - bb
        points = (bb[:, None, :] + alphas[None, :, None] * diff[:, None, :]).reshape(b * steps, -1)
        points.requires_grad_(True)
        with torch.enable_grad(), torch.autocast(x.device.type, dtype=torch.bfloat16, enabled=low_precision):
            out = _select(f(points, *[e.repeat_interleave(steps, 0) for e in extras]), tb, steps)
            out = out.float()
            scalar_output = out.dim() == 1
            if scalar_output:
                grads = torch.autograd.grad(out.sum(), points)[0][:, None, :]
            else:
                grads = torch.stack(
                    [torch.autograd.grad(out[:, o].sum(), points, retain_graph=True)[0] for o in range(out.shape[1])],
                    dim=1,
                )
        # grads: [b*steps, O, F] -> quadrature over steps -> [b, O, F]
        avg = torch.einsum("bsof,s->bof", grads.view(b, steps, grads.shape[1], -1), weights)
        attr = avg * diff[:, None, :]
        with torch.no_grad():
            both_tb = torch.cat([tb, tb]) if isinstance(tb, Tensor) else tb
            ends = _select(f(torch.cat([xb, bb]), *[torch.cat([e, e]) for e in extras]), both_tb, 1)
            gain = ends[:b] - ends[b:]
        if gain.dim() == 1:
            gain = gain[:, None]
        attributions.append(attr.detach())
        deltas.append(attr.sum(-1).detach() - gain)
    attr_all = torch.cat(attributions)
    delta_all = torch.cat(deltas)
    if scalar_output:
        return attr_all[:, 0], delta_all[:, 0]
    return attr_all, delta_all


DELTA_RTOL = 0.05
"""A sample's IG has converged when ``|delta| <= DELTA_RTOL * sum_i |IG_i| + DELTA_ATOL``: the
quadrature error is small against the attribution mass that the shares ``|IG_i| / sum |IG|``
divide by. (Not against ``|f(x) - f(x')|``, which can be far smaller where the output rises and
falls along the path: the shipped intersection policy's samples, whose attributions then cancel.)"""

DELTA_ATOL = 1e-3
"""See :data:`DELTA_RTOL` (units of the explained output: an action mean or a probability)."""

REFINE_FACTOR = 4
"""Each refinement round of :func:`integrated_gradients_refined` multiplies the points by this."""


def integrated_gradients_refined(
    f: Callable[..., Tensor],
    x: Tensor,
    baseline: Tensor,
    steps: int = 50,
    max_steps: int | None = None,
    rtol: float = DELTA_RTOL,
    atol: float = DELTA_ATOL,
    target: int | Tensor | None = None,
    extra_args: Sequence[Tensor] = (),
    batch_size: int | None = None,
    method: str = "gausslegendre",
    progress: bool = False,
    precision: str = "float32",
) -> tuple[Tensor, Tensor, Tensor]:
    """:func:`integrated_gradients` with ``steps`` points, then again with :data:`REFINE_FACTOR`
    times as many (up to ``max_steps``) for the samples that have not converged
    (``|delta| > rtol * sum_i |IG_i| + atol``; for vector outputs, in any output), each sample
    keeping the result with the smallest ``|delta|``.

    Args:
        max_steps: the most points a sample gets (default ``16 * steps``; ``steps``: no refinement).
        rtol, atol: the convergence tolerance.
        batch_size, method, progress, precision: as :func:`integrated_gradients`'s;
            ``batch_size`` is scaled down as the points grow.

    Returns:
        ``(attributions, delta, steps_used [N] long)``: the points each sample's result used.
    """
    max_steps = 16 * steps if max_steps is None else max_steps
    if max_steps < steps:
        raise ValueError(f"max_steps must be >= steps ({steps}), got {max_steps}")
    if rtol < 0 or atol < 0:
        raise ValueError(f"rtol and atol must be >= 0, got {rtol}, {atol}")
    attr, delta = integrated_gradients(
        f,
        x,
        baseline,
        steps=steps,
        target=target,
        extra_args=extra_args,
        batch_size=batch_size,
        method=method,
        progress=progress,
        precision=precision,
    )
    n = x.shape[0]
    used = torch.full((n,), steps, dtype=torch.long)
    cur = steps
    while cur < max_steps:
        bad = (delta.abs() > rtol * attr.abs().sum(-1) + atol).reshape(n, -1).any(1).cpu()
        if not bool(bad.any()):
            break
        cur = min(cur * REFINE_FACTOR, max_steps)
        rows = bad.nonzero().squeeze(1)
        rows_x = rows.to(x.device)
        base_r = baseline if baseline.dim() == 1 else baseline[rows_x]
        tgt = target[rows_x] if isinstance(target, Tensor) else target
        b = None if batch_size is None else max(1, int(batch_size) * steps // cur)
        extra_r = [e[rows_x] for e in extra_args]
        a_r, d_r = integrated_gradients(
            f,
            x[rows_x],
            base_r,
            steps=cur,
            target=tgt,
            extra_args=extra_r,
            batch_size=b,
            method=method,
            progress=progress,
            precision=precision,
        )
        better = d_r.abs().reshape(len(rows), -1).amax(1) < delta[rows_x].abs().reshape(len(rows), -1).amax(1)
        keep = rows_x[better.to(rows_x.device)]
        attr[keep] = a_r[better.to(a_r.device)]
        delta[keep] = d_r[better.to(d_r.device)]
        used[keep.cpu()] = cur
    return attr, delta, used


def is_discrete_action_type(action_type: str) -> bool:
    """Whether an engine ``action_type`` has discrete actions (``mazone.core.actions.ADAPTERS``).

    ``"continuous"`` and the other box types (``acc``, ``steer_gas_brake``) are continuous; the
    generic name ``"discrete"`` is discrete.
    """
    from mazone.core.actions import ADAPTERS

    if action_type in ADAPTERS:
        return bool(ADAPTERS[action_type].discrete)
    if action_type in ("continuous", "discrete"):
        return action_type == "discrete"
    raise ValueError(f"action_type must be one of {sorted(ADAPTERS)} or 'discrete', got {action_type!r}")


def policy_output_fn(
    actor: Callable[[Tensor], Tensor], action_type: str | None = None, discrete: bool | None = None
) -> Callable[..., Tensor]:
    """The policy output IG explains, as ``fn(obs [M, F], action_mask [M, n] | None) -> [M, O]``.

    Continuous policies: ``actor(obs)`` is the action mean [M, A] (explained per action
    dimension). Discrete policies: ``actor(obs)`` are logits [M, n] and the output is the action
    probabilities, ``softmax`` over the allowed actions (``action_mask`` True = allowed; masked
    actions get probability 0 and no gradient).

    Args:
        actor: obs [M, F] -> action mean or logits.
        action_type: the engine action type (decides discreteness when ``discrete`` is None).
        discrete: whether the policy is discrete (e.g. the loader's ``Policy.discrete``).

    """
    if discrete is None:
        if action_type is None:
            raise ValueError("policy_output_fn needs action_type or discrete")
        discrete = is_discrete_action_type(action_type)
    if not discrete:

        def action_mean(obs: Tensor, action_mask: Tensor | None = None) -> Tensor:
            return actor(obs)

        return action_mean

    def action_probabilities(obs: Tensor, action_mask: Tensor | None = None) -> Tensor:
        logits = actor(obs)
        if action_mask is not None:
            logits = logits.masked_fill(~action_mask.bool(), float("-inf"))
        return torch.softmax(logits, dim=-1)

    return action_probabilities
