import pytest
import torch
from tensordict import TensorDict

from mazone.policies.networks import (
    ACTION_MASK_GROUP,
    MLPPolicyModel,
    ResidualSetModel,
    ResidualSetNet,
    layout_to_ranges,
)

K, D = 4, 6  # neighbor slots, features per slot
LAYOUT = {
    "ego": slice(0, 5),
    **{f"neighbor_{k}": slice(5 + k * D, 5 + (k + 1) * D) for k in range(K)},
    "route": slice(5 + K * D, 5 + K * D + 8),
    "sensors": slice(5 + K * D + 8, 5 + K * D + 11),
}
F = 5 + K * D + 11
FC = F + 7  # critic: policy features + privileged features
GAUSS = {"class_name": "GaussianDistribution", "init_std": 0.5, "std_type": "log"}
CAT = {"class_name": "mazone.policies.distributions:MaskedCategorical"}
GROUPS = {"actor": ["policy"], "critic": ["critic"]}


def _obs(n=32, seed=0, mask=None):
    g = torch.Generator().manual_seed(seed)
    data = {
        "policy": torch.rand(n, F, generator=g) * 2 - 1,
        "critic": torch.rand(n, FC, generator=g),
    }
    if mask is not None:
        data[ACTION_MASK_GROUP] = mask
    return TensorDict(data, batch_size=[n])


def _model(obs, output_dim=2, dist=GAUSS, obs_set="actor", act="tanh"):
    torch.manual_seed(0)
    return ResidualSetModel(
        obs,
        GROUPS,
        obs_set,
        output_dim,
        observation_layout=layout_to_ranges(LAYOUT),
        encoder_dim=16,
        hidden_dim=32,
        distribution_cfg=dist,
        output_activation=act,
    )


def test_gaussian_head_tanh_mean_state_independent_std():
    obs = _obs()
    model = _model(obs)
    mean = model(obs)
    assert mean.shape == (32, 2) and mean.abs().max() <= 1.0
    sample = model(obs, stochastic_output=True)
    assert sample.shape == (32, 2)
    torch.testing.assert_close(model.output_mean, mean)
    std = model.output_std
    assert torch.allclose(std, torch.full_like(std, 0.5))  # same std for every state
    assert len(list(model.distribution.parameters())) == 1
    torch.testing.assert_close(model.actor_output(obs["policy"]), mean)


def test_neighbor_pooling_is_permutation_invariant():
    obs = _obs()
    model = _model(obs)
    x = obs["policy"]
    perm = x.clone()
    slots = [x[:, LAYOUT[f"neighbor_{k}"]] for k in range(K)]
    for new_k, old_k in enumerate([2, 0, 3, 1]):
        perm[:, LAYOUT[f"neighbor_{new_k}"]] = slots[old_k]
    torch.testing.assert_close(model.actor_output(perm), model.actor_output(x))
    ego_changed = x.clone()
    ego_changed[:, 0] += 0.5
    assert not torch.allclose(model.actor_output(ego_changed), model.actor_output(x))


@pytest.mark.parametrize("activation", ["relu", "elu"])
def test_pooling_before_the_last_relu_is_exact(activation):
    # ReLU nets pool the pre-activations and apply the ReLU once (cheaper); values and gradients
    # must equal encoding every slot fully and then pooling, also with tied (empty) slots.
    torch.manual_seed(0)
    net = ResidualSetNet(F, 2, layout_to_ranges(LAYOUT), encoder_dim=16, hidden_dim=32, activation=activation)
    assert net._pool_before_act == (activation == "relu")
    x = torch.randn(256, F) * 2
    x[:128, 5 : 5 + K * D] = 0.0  # every slot the same: ties in the pooling
    x[128:160, 5 : 5 + K * D] = -5.0
    net.zero_grad()
    xa = x.clone().requires_grad_(True)
    net(xa).square().sum().backward()
    grads = [p.grad.clone() for p in net.parameters()]
    net.zero_grad()
    xb = x.clone().requires_grad_(True)
    nb = xb.index_select(-1, net.neighbor_index).unflatten(-1, (K, D))
    pooled = net.neighbor_encoder(nb).amax(dim=-2)  # the plain form
    ego = net.ego_encoder(xb.index_select(-1, net.ego_index))
    route = net.route_encoder(xb.index_select(-1, net.route_index))
    other = net.other_encoder(xb.index_select(-1, net.other_index))
    ref = net.head(net.blocks(net.project(torch.cat([ego, pooled, route, other], -1))))
    ref.square().sum().backward()
    assert torch.equal(net(x), ref)
    assert torch.equal(xa.grad, xb.grad)
    assert all(torch.equal(g, p.grad) for g, p in zip(grads, net.parameters(), strict=True))


def test_one_shared_neighbor_encoder_and_three_residual_blocks():
    net = _model(_obs()).core
    assert isinstance(net, ResidualSetNet)
    assert net.num_neighbors == K and net.neighbor_dim == D
    assert len(net.blocks) == 3
    assert net.neighbor_encoder[0].in_features == D


def test_gradient_reaches_every_input_column():
    # The highway paper found a concatenation bug that cut gradients to part of the input.
    obs = _obs(n=64)
    for obs_set, width in (("actor", F), ("critic", FC)):
        model = _model(
            obs,
            output_dim=1 if obs_set == "critic" else 2,
            dist=None if obs_set == "critic" else GAUSS,
            obs_set=obs_set,
            act=None if obs_set == "critic" else "tanh",
        )
        x = obs["policy" if obs_set == "actor" else "critic"].clone().requires_grad_(True)
        model.actor_output(x).sum().backward()
        assert x.grad.shape[-1] == width
        assert torch.all(x.grad.abs().sum(0) > 0), obs_set


def test_categorical_head_respects_mask_group():
    mask = torch.zeros(256, 5, dtype=torch.bool)
    mask[:, 1] = True
    mask[::2, 3] = True
    obs = _obs(n=256, mask=mask)
    model = _model(obs, output_dim=5, dist=CAT, act=None)
    for _ in range(5):
        a = model(obs, stochastic_output=True)
        assert a.shape == (256, 5) and torch.all(mask[torch.arange(256), a.argmax(-1)])
    det = model(obs)
    assert torch.all(mask[torch.arange(256), det.argmax(-1)])
    logits = model.actor_output(obs["policy"])
    assert logits.shape == (256, 5)
    masked = model.actor_output(obs["policy"], mask=mask)
    assert torch.all(masked[~mask] < -1e30)
    # near-uniform initial policy over the allowed actions
    model(obs, stochastic_output=True)
    assert torch.allclose(model.distribution.probs[1::2, 1], torch.ones(128), atol=1e-6)
    assert torch.allclose(model.distribution.probs[::2, [1, 3]], torch.full((128, 2), 0.5), atol=0.05)


def test_mlp_model_heads():
    mask = torch.ones(8, 3, dtype=torch.bool)
    mask[:, 0] = False
    obs = _obs(n=8, mask=mask)
    model = MLPPolicyModel(obs, GROUPS, "actor", 3, hidden_dims=[16], distribution_cfg=CAT)
    a = model(obs, stochastic_output=True)
    assert torch.all(a[:, 0] == 0)
    critic = MLPPolicyModel(obs, GROUPS, "critic", 1, hidden_dims=[16, 16])
    assert critic(obs).shape == (8, 1)
    with pytest.raises(ValueError, match="hidden_dims"):
        MLPPolicyModel(obs, GROUPS, "actor", 3, hidden_dims=[])


def test_layout_errors_are_clear():
    obs = _obs()
    ranges = layout_to_ranges(LAYOUT)
    bad = dict(ranges)
    del bad["route"]
    with pytest.raises(ValueError, match="'route'"):
        ResidualSetNet(F, 2, bad)
    bad = dict(ranges, neighbor_1=[ranges["neighbor_1"][0], ranges["neighbor_1"][1] - 1])
    with pytest.raises(ValueError, match="equal widths"):
        ResidualSetNet(F, 2, bad)
    with pytest.raises(ValueError, match="start < stop"):
        ResidualSetNet(F, 2, dict(ranges, ego=[0, F + 1]))
    with pytest.raises(ValueError, match="output_activation"):
        _model(obs, output_dim=5, dist=CAT, act="tanh")
    with pytest.raises(ValueError, match="contiguous"):
        layout_to_ranges({"ego": slice(0, 4, 2)})


@pytest.mark.parametrize("until", [None, 300])
def test_normalizer_update_matches_rsl_rl(until):
    """The two-pass variance update keeps rsl-rl's EmpiricalNormalization state (same formulas),
    stops at ``until`` and does nothing in eval mode."""
    from rsl_rl.modules import EmpiricalNormalization

    from mazone.policies.networks import update_normalizer

    ref, ours = EmpiricalNormalization(F, until=until), EmpiricalNormalization(F, until=until)
    g = torch.Generator().manual_seed(3)
    for n in (128, 64, 256, 32):
        x = torch.randn(n, F, generator=g) * torch.linspace(0.1, 50.0, F) + torch.linspace(-100.0, 100.0, F)
        ref.update(x)
        update_normalizer(ours, x)
        for name in ("_mean", "_var", "_std", "count"):
            torch.testing.assert_close(getattr(ours, name), getattr(ref, name), rtol=1e-5, atol=1e-4)
    assert int(ours.count) == (256 + 128 + 64 if until else 480)
    ours.eval()
    before = {k: v.clone() for k, v in ours.state_dict().items()}
    update_normalizer(ours, torch.randn(16, F))
    assert all(torch.equal(before[k], v) for k, v in ours.state_dict().items())


def test_model_update_normalization_uses_its_groups():
    model = ResidualSetModel(
        _obs(), GROUPS, "critic", 1, observation_layout=layout_to_ranges(LAYOUT), obs_normalization=True
    )
    obs = _obs(200, seed=4)
    model.update_normalization(obs)
    torch.testing.assert_close(model.obs_normalizer.mean, obs["critic"].mean(0))
    torch.testing.assert_close(model.obs_normalizer.std, obs["critic"].std(0, unbiased=False), rtol=1e-5, atol=1e-6)


def test_contiguous_columns_are_views_with_the_same_output():
    """Contiguous column sets are read by narrow, the others by index_select: the same forward."""
    net = ResidualSetNet(FC, 2, layout_to_ranges(LAYOUT), encoder_dim=8, hidden_dim=16)
    assert net._spans["ego_index"] == (0, 5) and net._spans["neighbor_index"] == (5, K * D)
    assert net._spans["other_index"] == (5 + K * D + 8, 3 + 7)
    x = _obs(64)["critic"]
    assert net._columns(x, "ego_index").data_ptr() == x.data_ptr()  # a view, not a copy
    out = net(x)
    net._spans = dict.fromkeys(net._spans)  # every part through index_select
    torch.testing.assert_close(net(x), out, rtol=1e-6, atol=1e-6)


def test_column_spans_follow_loaded_index_buffers():
    """A state dict with other index buffers: the loaded buffers decide the columns read."""
    other = dict(LAYOUT, ego=slice(FC - 5, FC))  # the same widths: ego from the critic's last columns
    a = ResidualSetNet(FC, 2, layout_to_ranges(LAYOUT), encoder_dim=8, hidden_dim=16)
    b = ResidualSetNet(FC, 2, layout_to_ranges(other), encoder_dim=8, hidden_dim=16)
    a.load_state_dict(b.state_dict())
    assert a._spans["ego_index"] == (FC - 5, 5) and a._spans["other_index"] is None
    x = _obs(16)["critic"]
    torch.testing.assert_close(a(x), b(x))
