import pytest
import torch
from rsl_rl.utils import resolve_class
from torch.distributions import Categorical, kl_divergence

from mazone.policies.distributions import MaskedCategorical, apply_action_mask

N_ACTIONS = 5


def _random(rows=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    logits = torch.randn(rows, N_ACTIONS, generator=g) * 2.0
    mask = torch.rand(rows, N_ACTIONS, generator=g) > 0.4
    mask[torch.arange(rows), torch.randint(0, N_ACTIONS, (rows,), generator=g)] = True
    return logits, mask


def _reference(logits, mask):
    """torch Categorical over the allowed actions only (probabilities renormalized)."""
    p = torch.softmax(logits, -1) * mask
    return Categorical(probs=p / p.sum(-1, keepdim=True))


def test_resolves_through_rsl_rl_class_name():
    cls, kwargs = resolve_class({"class_name": "mazone.policies.distributions:MaskedCategorical"})
    assert cls is MaskedCategorical and kwargs == {}


def test_unmasked_matches_torch_categorical():
    logits, _ = _random()
    d = MaskedCategorical(N_ACTIONS)
    d.update(logits)
    ref = Categorical(logits=logits)
    actions = torch.nn.functional.one_hot(torch.arange(64) % N_ACTIONS, N_ACTIONS).float()
    torch.testing.assert_close(d.log_prob(actions), ref.log_prob(torch.arange(64) % N_ACTIONS))
    torch.testing.assert_close(d.entropy, ref.entropy())
    torch.testing.assert_close(d.probs, ref.probs)
    torch.testing.assert_close(d.mean, ref.probs)
    torch.testing.assert_close(d.std, torch.sqrt(ref.probs * (1 - ref.probs)))


def test_masked_log_prob_entropy_match_renormalized_reference():
    logits, mask = _random(seed=1)
    d = MaskedCategorical(N_ACTIONS)
    d.update(logits, mask=mask)
    ref = _reference(logits, mask)
    assert torch.all(d.probs[~mask] == 0.0)
    torch.testing.assert_close(d.probs, ref.probs)
    torch.testing.assert_close(d.entropy, ref.entropy())
    allowed_index = mask.float().argmax(-1)  # first allowed action of each row
    onehot = torch.nn.functional.one_hot(allowed_index, N_ACTIONS).float()
    torch.testing.assert_close(d.log_prob(onehot), ref.log_prob(allowed_index))


def test_masked_actions_are_never_sampled_and_frequencies_match():
    torch.manual_seed(0)
    logits = torch.tensor([[3.0, 0.0, 1.0, -1.0, 2.0]]).repeat(20000, 1)
    mask = torch.tensor([[True, False, True, True, False]]).repeat(20000, 1)
    d = MaskedCategorical(N_ACTIONS)
    d.update(logits, mask=mask)
    samples = d.sample()
    assert samples.shape == (20000, N_ACTIONS)
    assert torch.all(samples.sum(-1) == 1.0)
    counts = samples.sum(0)
    assert counts[1] == 0 and counts[4] == 0
    expected = _reference(logits[:1], mask[:1]).probs[0]
    torch.testing.assert_close(counts / 20000, expected, atol=0.015, rtol=0)


def test_deterministic_output_is_best_allowed_action():
    logits = torch.tensor([[5.0, 1.0, 2.0, 0.0, 0.0]])
    mask = torch.tensor([[False, True, True, True, True]])
    d = MaskedCategorical(N_ACTIONS)
    out = d.deterministic_output(logits, mask=mask)
    torch.testing.assert_close(out, torch.tensor([[0.0, 0.0, 1.0, 0.0, 0.0]]))
    assert d.deterministic_output(logits).argmax(-1).item() == 0


def test_kl_matches_torch_and_is_finite_with_masks():
    logits, mask = _random(seed=2)
    new_logits = logits + 0.3 * torch.randn_like(logits)
    d = MaskedCategorical(N_ACTIONS)
    d.update(logits)
    old = d.params
    d.update(new_logits)
    torch.testing.assert_close(
        d.kl_divergence(old, d.params),
        kl_divergence(Categorical(logits=logits), Categorical(logits=new_logits)),
    )
    d.update(logits, mask=mask)
    old = d.params
    d.update(new_logits, mask=mask)
    kl = d.kl_divergence(old, d.params)
    torch.testing.assert_close(kl, kl_divergence(_reference(logits, mask), _reference(new_logits, mask)))
    assert torch.isfinite(kl).all() and (kl >= -1e-6).all()
    d.update(logits, mask=mask)
    assert torch.all(d.kl_divergence(d.params, d.params).abs() < 1e-6)


def test_gradients_are_finite_with_masks():
    logits, mask = _random(seed=3)
    logits.requires_grad_(True)
    d = MaskedCategorical(N_ACTIONS)
    d.update(logits, mask=mask)
    actions = d.sample()
    (d.log_prob(actions).sum() + d.entropy.sum()).backward()
    assert torch.isfinite(logits.grad).all()
    assert torch.all(logits.grad[~mask] == 0.0)


def test_bad_masks_raise():
    logits, mask = _random()
    d = MaskedCategorical(N_ACTIONS)
    bad = mask.clone()
    bad[3] = False
    with pytest.raises(ValueError, match="at least one action"):
        d.update(logits, mask=bad)
    with pytest.raises(ValueError, match="bool"):
        apply_action_mask(logits, mask.float())
    with pytest.raises(ValueError, match="actions"):
        apply_action_mask(logits, mask[:, :3])
    with pytest.raises(ValueError, match="output_dim"):
        MaskedCategorical(1)
    with pytest.raises(RuntimeError, match="update"):
        _ = MaskedCategorical(N_ACTIONS).entropy
