import numpy as np
import pytest
import torch
from captum.attr import IntegratedGradients
from torch import nn

from mazone.explain.ig import (
    integrated_gradients,
    integrated_gradients_refined,
    integration_points,
    policy_output_fn,
)

torch.set_num_threads(1)


def _mlp(num_in: int, num_out: int, seed: int = 0) -> nn.Module:
    torch.manual_seed(seed)
    return nn.Sequential(
        nn.Linear(num_in, 32), nn.Tanh(), nn.Linear(32, 32), nn.ReLU(), nn.Linear(32, num_out)
    ).double()


@pytest.mark.parametrize("method", ["gausslegendre", "riemann_trapezoid", "riemann_middle"])
def test_matches_captum_per_sample_target(method):
    net = _mlp(7, 5)
    fn = policy_output_fn(net, "discrete")
    torch.manual_seed(1)
    x = torch.randn(40, 7, dtype=torch.float64)
    base = torch.randn(7, dtype=torch.float64) * 0.1
    target = torch.randint(0, 5, (40,))
    ours, delta = integrated_gradients(fn, x, base, steps=20, target=target, batch_size=7, method=method)
    ref, ref_delta = IntegratedGradients(lambda z: fn(z)).attribute(
        x,
        baselines=base.expand_as(x),
        target=target,
        n_steps=20,
        method=method,
        return_convergence_delta=True,
    )
    torch.testing.assert_close(ours, ref, atol=1e-5, rtol=0)
    torch.testing.assert_close(delta, ref_delta, atol=1e-5, rtol=0)


def test_matches_captum_float32_with_mask_and_all_outputs():
    net = _mlp(6, 4).float()
    fn = policy_output_fn(net, "discrete")
    torch.manual_seed(2)
    x = torch.randn(30, 6)
    mask = torch.rand(30, 4) > 0.3
    mask[:, 0] = True
    ours, delta = integrated_gradients(fn, x, torch.zeros(6), steps=50, extra_args=(mask,))
    assert ours.shape == (30, 4, 6) and delta.shape == (30, 4)
    ig = IntegratedGradients(fn)
    for k in range(4):
        ref = ig.attribute(x, baselines=torch.zeros_like(x), target=k, n_steps=50, additional_forward_args=(mask,))
        torch.testing.assert_close(ours[:, k], ref, atol=1e-5, rtol=0)
    # masked actions have probability 0 everywhere on the path: no attribution
    assert torch.all(ours.permute(0, 2, 1)[~mask[:, None, :].expand(30, 6, 4)] == 0)


def test_completeness_delta_small():
    torch.manual_seed(5)  # smooth network: Gauss-Legendre converges exponentially
    net = nn.Sequential(nn.Linear(10, 32), nn.Tanh(), nn.Linear(32, 2), nn.Tanh()).double()
    fn = policy_output_fn(net, "continuous")
    x = torch.randn(64, 10, dtype=torch.float64)
    attr, delta = integrated_gradients(fn, x, torch.zeros(10, dtype=torch.float64), steps=50, target=1)
    with torch.no_grad():
        gain = fn(x)[:, 1] - fn(torch.zeros(1, 10, dtype=torch.float64))[:, 1]
    assert attr.shape == (64, 10)
    assert delta.abs().max() < 1e-6 * max(1.0, gain.abs().max().item())
    torch.testing.assert_close(attr.sum(1) - gain, delta)
    assert gain.abs().mean() > 1e-2  # the test would notice a zero attribution


def test_linear_model_closed_form():
    torch.manual_seed(3)
    w = torch.randn(5, dtype=torch.float64)

    def f(z):
        return z @ w + 0.7

    x = torch.randn(9, 5, dtype=torch.float64)
    base = torch.randn(9, 5, dtype=torch.float64)
    attr, delta = integrated_gradients(f, x, base, steps=3)
    torch.testing.assert_close(attr, (x - base) * w)
    torch.testing.assert_close(delta, torch.zeros(9, dtype=torch.float64))


def test_quadratic_exact_for_gauss_legendre_and_trapezoid_error():
    # f = sum z^2: IG_i = x_i^2 - x'_i^2 * ... exactly (x_i - b_i)(x_i + b_i) for any exact rule
    def f(z):
        return (z**2).sum(1)

    x = torch.tensor([[1.0, -2.0, 0.5]], dtype=torch.float64)
    b = torch.tensor([0.5, 1.0, 0.0], dtype=torch.float64)
    attr, _ = integrated_gradients(f, x, b, steps=2)
    torch.testing.assert_close(attr, (x - b) * (x + b))
    alphas, weights = integration_points(50, "gausslegendre")
    assert alphas.min() > 0 and alphas.max() < 1
    assert abs(weights.sum().item() - 1) < 1e-12


def test_bfloat16_close_to_float32():
    torch.manual_seed(4)
    net = nn.Sequential(nn.Linear(12, 64), nn.Tanh(), nn.Linear(64, 3))
    fn = policy_output_fn(net, "discrete")
    x = torch.randn(50, 12)
    t = torch.randint(0, 3, (50,))
    exact, _ = integrated_gradients(fn, x, torch.zeros(12), target=t)
    fast, _ = integrated_gradients(fn, x, torch.zeros(12), target=t, precision="bfloat16")
    assert (fast - exact).norm() / exact.norm() < 0.05
    assert (fast - exact).abs().max() > 0  # bfloat16 arithmetic really ran


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"steps": 0}, "steps"),
        ({"method": "simpson"}, "method"),
        ({"batch_size": 0}, "batch_size"),
        ({"precision": "half"}, "precision"),
        ({"target": torch.zeros(3, dtype=torch.long)}, "target"),
        ({"target": 9}, "target"),
    ],
)
def test_bad_arguments(kwargs, match):
    fn = policy_output_fn(_mlp(4, 2).float(), "continuous")
    with pytest.raises(ValueError, match=match):
        integrated_gradients(fn, torch.zeros(5, 4), torch.zeros(4), **kwargs)


def test_bad_inputs():
    fn = policy_output_fn(_mlp(4, 2).float(), "continuous")
    with pytest.raises(ValueError, match="x must be"):
        integrated_gradients(fn, torch.zeros(0, 4), torch.zeros(4))
    with pytest.raises(ValueError, match="floating-point"):
        integrated_gradients(fn, torch.zeros(2, 4, dtype=torch.long), torch.zeros(4))


def test_bad_baseline_shape():
    fn = policy_output_fn(_mlp(4, 2).float(), "continuous")
    with pytest.raises(ValueError, match="baseline"):
        integrated_gradients(fn, torch.zeros(5, 4), torch.zeros(3))


def test_discreteness_of_action_types():
    from mazone.explain.ig import is_discrete_action_type

    assert not is_discrete_action_type("continuous")
    assert not is_discrete_action_type("acc") and not is_discrete_action_type("steer_gas_brake")
    assert is_discrete_action_type("meta") and is_discrete_action_type("maneuver")
    assert is_discrete_action_type("discrete")
    with pytest.raises(ValueError, match="action_type"):
        is_discrete_action_type("teleport")
    net = _mlp(3, 1).float()
    x = torch.randn(4, 3)
    # a one-dimensional continuous action (acc) is its mean, not a softmax over one logit
    torch.testing.assert_close(policy_output_fn(net, "acc")(x), net(x))
    torch.testing.assert_close(policy_output_fn(net, discrete=False)(x), net(x))
    with pytest.raises(ValueError, match="action_type or discrete"):
        policy_output_fn(net)


def _steep(points):
    """A sum of steep sigmoids: 50 Gauss-Legendre points miss the transitions of some samples."""
    return torch.tanh(40.0 * (points[:, 0] - 0.5)) + torch.tanh(25.0 * (points[:, 1] + 0.2)) + 0.1 * points[:, 2]


def test_refined_converges_where_the_first_pass_does_not():
    torch.manual_seed(0)
    x = torch.rand(40, 3, dtype=torch.float64) * 2 - 1
    base = torch.zeros(3, dtype=torch.float64)
    attr0, delta0 = integrated_gradients(_steep, x, base, steps=10)
    attr, delta, used = integrated_gradients_refined(_steep, x, base, steps=10, max_steps=640)
    tol = 0.05 * attr0.abs().sum(-1) + 1e-3
    first_ok = delta0.abs() <= tol
    assert 0 < int(first_ok.sum()) < len(x)  # the test needs both kinds of samples
    # converged samples keep the first pass bit for bit; the others got more points and converged
    assert torch.equal(attr[first_ok], attr0[first_ok]) and (used[first_ok] == 10).all()
    assert (used[~first_ok] > 10).all() and set(used.tolist()) <= {10, 40, 160, 640}
    assert (delta.abs() <= 0.05 * attr.abs().sum(-1) + 1e-3).all()
    # and they match a fine quadrature of the same integral within that tolerance (each
    # feature's own error: the tanh terms depend on one feature each, so nothing cancels)
    fine, _ = integrated_gradients(_steep, x, base, steps=4000)
    assert ((attr - fine).abs().sum(-1) <= 0.05 * fine.abs().sum(-1) + 1e-3).all()
    assert not ((attr0 - fine).abs().sum(-1) <= 0.05 * fine.abs().sum(-1) + 1e-3).all()
    # no refinement when max_steps == steps
    a1, d1, u1 = integrated_gradients_refined(_steep, x, base, steps=10, max_steps=10)
    assert torch.equal(a1, attr0) and torch.equal(d1, delta0) and (u1 == 10).all()
    with pytest.raises(ValueError, match="max_steps"):
        integrated_gradients_refined(_steep, x, base, steps=10, max_steps=5)


def test_many_gauss_legendre_points_match_numpy():
    nodes, weights = integration_points(600)
    ref_nodes, ref_weights = np.polynomial.legendre.leggauss(600)
    np.testing.assert_allclose(nodes.numpy(), 0.5 * (1 + ref_nodes), atol=1e-13)
    np.testing.assert_allclose(weights.numpy(), 0.5 * ref_weights, atol=1e-13)
    assert weights.sum().item() == pytest.approx(1.0, abs=1e-12)
