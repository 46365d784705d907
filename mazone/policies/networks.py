"""Policy and value networks as rsl-rl model classes.

rsl-rl builds its actor and critic from ``cfg["actor"]`` / ``cfg["critic"]`` by ``class_name``
(``"mazone.policies.networks:ResidualSetModel"``) and calls them with the observation
:class:`~tensordict.TensorDict`. Two models are provided, with the same interface as
:class:`rsl_rl.models.MLPModel`:

- :class:`ResidualSetModel`: the highway paper's network (Pankiewicz & Kowalczyk 2022, Fig. 1):
  an ego encoder; **one** shared encoder applied to every neighbor slot and max-pooled over the
  slots (invariant to their order); a route encoder; an encoder for the remaining features; the
  encodings concatenated, projected, and passed through 3 residual blocks to the output head.
- :class:`MLPPolicyModel`: a plain MLP on the concatenated observation.

Heads: with rsl-rl's ``GaussianDistribution`` (``std_type="log"``: a state-independent, trainable
log std) and ``output_activation="tanh"`` the network outputs the action mean in [-1, 1]; with
:class:`mazone.policies.distributions.MaskedCategorical` it outputs logits and reads the action mask
from the observation group ``"action_mask"`` (bool ``[N, n]``) when the observations carry it.

:meth:`PolicyModel.actor_output` maps a plain observation tensor ``[N, F]`` to the action mean
``[N, A]`` or the logits ``[N, n]``; the loader exposes it as ``Policy.actor`` for attribution.
"""

from __future__ import annotations

import torch
import torch.nn as nn
from rsl_rl.modules import MLP, EmpiricalNormalization
from rsl_rl.modules.distribution import Distribution
from rsl_rl.utils import resolve_class, resolve_nn_activation, unpad_trajectories
from tensordict import TensorDict

from mazone.policies.distributions import MaskedCategorical, apply_action_mask

ACTION_MASK_GROUP = "action_mask"
"""Name of the observation group that carries the boolean action mask ``[N, n]``."""

_OUTPUT_ACTIVATIONS = (None, "tanh")


def update_normalizer(norm: EmpiricalNormalization, x: torch.Tensor) -> None:
    """``norm.update(x)`` (rsl-rl's running mean and variance of the batch ``x [N, F]``, the same
    formulas and state), with the batch variance computed in two passes, ``mean((x - mean)^2)``,
    which is cheaper on CPU than ``torch.var(x, dim=0)`` on large rollouts. Distributed runs
    (rsl-rl's all-reduce) use rsl-rl's own update."""
    if not norm.training or (norm.until is not None and norm.count >= norm.until):
        return
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        norm.update(x)
        return
    count_x = torch.tensor(x.shape[0], dtype=norm.count.dtype, device=norm.count.device)
    mean_x = torch.mean(x, dim=0, keepdim=True)
    var_x = torch.mean((x - mean_x).square_(), dim=0, keepdim=True)
    norm.count += count_x
    rate = count_x / norm.count
    delta_mean = mean_x - norm._mean
    norm._mean += rate * delta_mean
    norm._var += rate * (var_x - norm._var + delta_mean * (mean_x - norm._mean))
    norm._std = torch.sqrt(norm._var)


class PolicyModel(nn.Module):
    """Shared rsl-rl model plumbing: observation groups, normalization, distribution, masking.

    Subclasses implement :meth:`_build_core` (input width -> output width network).
    """

    is_recurrent: bool = False

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        obs_normalization: bool = False,
        distribution_cfg: dict | None = None,
        output_activation: str | None = None,
        **core_kwargs: object,
    ) -> None:
        """Create the model.

        Args:
            obs: Example observations (used for group widths only).
            obs_groups: Observation set name -> list of groups (resolved by rsl-rl).
            obs_set: Which set feeds this model (``"actor"`` or ``"critic"``).
            output_dim: Output width (actions, or 1 for a critic).
            obs_normalization: Normalize inputs with running statistics.
            distribution_cfg: rsl-rl distribution config (``class_name`` + kwargs); ``None`` for a
                deterministic output (critic).
            output_activation: ``None`` or ``"tanh"`` (applied to the mean / output).
            **core_kwargs: Passed to :meth:`_build_core`.

        """
        super().__init__()
        if output_activation not in _OUTPUT_ACTIVATIONS:
            raise ValueError(f"output_activation must be one of {_OUTPUT_ACTIVATIONS}, got {output_activation!r}")
        self.obs_groups = list(obs_groups[obs_set])
        self.obs_dim = 0
        for group in self.obs_groups:
            if obs[group].dim() != 2:
                raise ValueError(f"observation group {group!r} must be 2-D [N, F], got {obs[group].shape}")
            self.obs_dim += int(obs[group].shape[-1])
        self.obs_normalization = bool(obs_normalization)
        self.obs_normalizer: nn.Module = (
            EmpiricalNormalization(self.obs_dim) if self.obs_normalization else nn.Identity()
        )
        if distribution_cfg is not None:
            dist_class, dist_kwargs = resolve_class(distribution_cfg)
            self.distribution: Distribution | None = dist_class(output_dim, **dist_kwargs)
            core_out = self.distribution.input_dim
        else:
            self.distribution = None
            core_out = output_dim
        self._masked = isinstance(self.distribution, MaskedCategorical)
        if self._masked and output_activation is not None:
            raise ValueError("output_activation must be None for a categorical (logits) head")
        self.output_activation = output_activation
        self.core = self._build_core(self.obs_dim, core_out, **core_kwargs)
        if self.distribution is not None:
            self.distribution.init_mlp_weights(self.core)

    def _build_core(self, input_dim: int, output_dim: int, **kwargs: object) -> nn.Module:
        raise NotImplementedError

    def actor_output(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """Plain-tensor forward: observations ``[N, obs_dim]`` -> action mean ``[N, A]`` or logits.

        For a categorical head the logits of disallowed actions (``mask`` False) are set to the
        smallest finite float when ``mask`` is given.
        """
        out = self.core(self.obs_normalizer(x))
        if self.output_activation == "tanh":
            out = torch.tanh(out)
        if self._masked and mask is not None:
            out = apply_action_mask(out, mask)
        return out

    def forward(
        self,
        obs: TensorDict,
        masks: torch.Tensor | None = None,
        hidden_state: None = None,
        stochastic_output: bool = False,
    ) -> torch.Tensor:
        """rsl-rl forward: a sample if ``stochastic_output`` else the deterministic output."""
        obs = unpad_trajectories(obs, masks) if masks is not None else obs
        action_mask = obs[ACTION_MASK_GROUP] if self._masked and ACTION_MASK_GROUP in obs.keys() else None
        out = self.core(self.get_latent(obs))
        if self.output_activation == "tanh":
            out = torch.tanh(out)
        if self.distribution is None:
            return out
        if self._masked:
            if stochastic_output:
                self.distribution.update(out, mask=action_mask)
                return self.distribution.sample()
            return self.distribution.deterministic_output(out, mask=action_mask)
        if stochastic_output:
            self.distribution.update(out)
            return self.distribution.sample()
        return self.distribution.deterministic_output(out)

    def get_latent(self, obs: TensorDict, masks: torch.Tensor | None = None, hidden_state: None = None) -> torch.Tensor:
        """Concatenate this model's observation groups and normalize them -> ``[N, obs_dim]``."""
        return self.obs_normalizer(torch.cat([obs[g] for g in self.obs_groups], dim=-1))

    def update_normalization(self, obs: TensorDict) -> None:
        """Update the running input statistics (no-op without ``obs_normalization``)."""
        if self.obs_normalization:
            update_normalizer(self.obs_normalizer, torch.cat([obs[g] for g in self.obs_groups], dim=-1))

    def reset(self, dones: torch.Tensor | None = None, hidden_state: None = None) -> None:
        """No recurrent state: nothing to reset."""

    def get_hidden_state(self) -> None:
        """No recurrent state."""
        return None

    def detach_hidden_state(self, dones: torch.Tensor | None = None) -> None:
        """No recurrent state: nothing to detach."""

    @property
    def output_mean(self) -> torch.Tensor:
        return self.distribution.mean

    @property
    def output_std(self) -> torch.Tensor:
        return self.distribution.std

    @property
    def output_entropy(self) -> torch.Tensor:
        return self.distribution.entropy

    @property
    def output_distribution_params(self) -> tuple[torch.Tensor, ...]:
        return self.distribution.params

    def get_output_log_prob(self, outputs: torch.Tensor) -> torch.Tensor:
        return self.distribution.log_prob(outputs)

    def get_kl_divergence(
        self, old_params: tuple[torch.Tensor, ...], new_params: tuple[torch.Tensor, ...]
    ) -> torch.Tensor:
        return self.distribution.kl_divergence(old_params, new_params)


class MLPPolicyModel(PolicyModel):
    """Plain MLP model (rsl-rl's ``MLP``) with the mazone heads (tanh mean, masked categorical).

    The arguments are :class:`PolicyModel`'s, with ``hidden_dims`` (the hidden layer widths, >= 1
    layer; default ``(128, 128)``) and ``activation`` (default ``"elu"``) as the core's.
    """

    def _build_core(
        self,
        input_dim: int,
        output_dim: int,
        hidden_dims: tuple[int, ...] | list[int] = (128, 128),
        activation: str = "elu",
    ) -> nn.Module:
        if len(hidden_dims) == 0 or min(hidden_dims) < 1:
            raise ValueError(f"hidden_dims must be a non-empty list of positive ints, got {hidden_dims}")
        return MLP(input_dim, output_dim, list(hidden_dims), activation)


class ResidualBlock(nn.Module):
    """``x -> act(x + W2 act(W1 x))`` with width ``dim`` (He et al. 2016)."""

    def __init__(self, dim: int, activation: str) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, dim)
        self.fc2 = nn.Linear(dim, dim)
        self.act = resolve_nn_activation(activation)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(x + self.fc2(self.act(self.fc1(x))))


class ResidualSetNet(nn.Module):
    """The highway paper's trunk on a flat observation ``[N, F]`` split by an observation layout.

    Parts (index sets into the input columns):
      - ``ego``: the layout's ``"ego"`` slice;
      - neighbors: ``"neighbor_0"`` ... ``"neighbor_{K-1}"``, equal widths ``D``, encoded by one
        shared encoder each and max-pooled over the ``K`` slots;
      - ``route``: the layout's ``"route"`` slice;
      - other: every remaining column (other sensors, and for a critic the privileged features
        appended after the policy features).
    """

    def __init__(
        self,
        input_dim: int,
        output_dim: int,
        observation_layout: dict[str, list[int] | tuple[int, int] | slice],
        encoder_dim: int = 64,
        hidden_dim: int = 128,
        num_residual_blocks: int = 3,
        activation: str = "elu",
    ) -> None:
        """Build the trunk.

        Args:
            input_dim: Width ``F`` of the input rows (>= every layout index).
            output_dim: Head width (action logits / mean width, or 1).
            observation_layout: name -> ``[start, stop)`` column ranges (or ``slice``) of the
                policy observation; needs ``"ego"``, ``"route"`` and ``"neighbor_0"``.
            encoder_dim: Width of every part encoding (>= 1).
            hidden_dim: Width of the residual trunk (>= 1).
            num_residual_blocks: Number of residual blocks (>= 0; the paper uses 3).
            activation: rsl-rl activation name.

        """
        super().__init__()
        if encoder_dim < 1 or hidden_dim < 1:
            raise ValueError(f"encoder_dim and hidden_dim must be >= 1, got {encoder_dim}, {hidden_dim}")
        if num_residual_blocks < 0:
            raise ValueError(f"num_residual_blocks must be >= 0, got {num_residual_blocks}")
        ranges = {name: _as_range(name, value, input_dim) for name, value in observation_layout.items()}
        for required in ("ego", "route", "neighbor_0"):
            if required not in ranges:
                raise ValueError(f"observation_layout needs a {required!r} entry; it has {sorted(ranges)}")
        neighbor_ranges = []
        while f"neighbor_{len(neighbor_ranges)}" in ranges:
            neighbor_ranges.append(ranges[f"neighbor_{len(neighbor_ranges)}"])
        widths = {len(r) for r in neighbor_ranges}
        if len(widths) != 1:
            raise ValueError(f"observation_layout: neighbor slots must have equal widths, got {sorted(widths)}")
        self.num_neighbors = len(neighbor_ranges)
        self.neighbor_dim = widths.pop()
        used = set(ranges["ego"]) | set(ranges["route"])
        for r in neighbor_ranges:
            used |= set(r)
        other = [c for c in range(input_dim) if c not in used]
        self.register_buffer("ego_index", torch.tensor(list(ranges["ego"]), dtype=torch.long))
        self.register_buffer("route_index", torch.tensor(list(ranges["route"]), dtype=torch.long))
        self.register_buffer(
            "neighbor_index",
            torch.tensor([c for r in neighbor_ranges for c in r], dtype=torch.long),
        )
        self.register_buffer("other_index", torch.tensor(other, dtype=torch.long))
        # Contiguous column sets are read as views (narrow), the others by index_select: copies
        # are a large part of a forward pass. The spans follow the index buffers (recomputed
        # after a load_state_dict).
        self._update_spans()
        self.register_load_state_dict_post_hook(lambda module, _keys: module._update_spans())

        def encoder(width: int, layers: int) -> nn.Sequential:
            modules: list[nn.Module] = [
                nn.Linear(width, encoder_dim),
                resolve_nn_activation(activation),
            ]
            for _ in range(layers - 1):
                modules += [nn.Linear(encoder_dim, encoder_dim), resolve_nn_activation(activation)]
            return nn.Sequential(*modules)

        self.ego_encoder = encoder(len(ranges["ego"]), 2)
        self.neighbor_encoder = encoder(self.neighbor_dim, 2)
        self.route_encoder = encoder(len(ranges["route"]), 1)
        self.other_encoder = encoder(len(other), 1) if other else None
        parts = 4 if other else 3
        self.project = nn.Sequential(nn.Linear(parts * encoder_dim, hidden_dim), resolve_nn_activation(activation))
        self.blocks = nn.Sequential(*[ResidualBlock(hidden_dim, activation) for _ in range(num_residual_blocks)])
        self.head = nn.Linear(hidden_dim, output_dim)
        # max_k relu(z_k) == relu(max_k z_k) exactly (ReLU is monotone), and so are the gradients
        # (both reach only the maximal z_k, and only where it is > 0): pooling before the last
        # ReLU saves its forward and backward pass over the K neighbour slots.
        self._pool_before_act = isinstance(self.neighbor_encoder[-1], nn.ReLU)

    def _pool_neighbors(self, neighbors: torch.Tensor) -> torch.Tensor:
        """``[N, K, D]`` -> ``[N, E]``: the shared encoder on every slot, max-pooled over the slots."""
        if not self._pool_before_act:
            return self.neighbor_encoder(neighbors).amax(dim=-2)
        *pre, act = self.neighbor_encoder
        h = neighbors
        for module in pre:
            h = module(h)
        return act(h.amax(dim=-2))

    def _update_spans(self) -> None:
        self._spans = {
            name: _span(getattr(self, name).tolist())
            for name in ("ego_index", "route_index", "neighbor_index", "other_index")
        }

    def _columns(self, x: torch.Tensor, name: str) -> torch.Tensor:
        """The columns of the index buffer ``name`` of ``x [..., F]`` (a view where contiguous)."""
        span = self._spans[name]
        return x.narrow(-1, *span) if span is not None else x.index_select(-1, getattr(self, name))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``[N, F]`` -> ``[N, output_dim]``."""
        ego = self.ego_encoder(self._columns(x, "ego_index"))
        neighbors = self._columns(x, "neighbor_index").unflatten(-1, (self.num_neighbors, self.neighbor_dim))
        pooled = self._pool_neighbors(neighbors)
        parts = [ego, pooled, self.route_encoder(self._columns(x, "route_index"))]
        if self.other_encoder is not None:
            parts.append(self.other_encoder(self._columns(x, "other_index")))
        return self.head(self.blocks(self.project(torch.cat(parts, dim=-1))))


class ResidualSetModel(PolicyModel):
    """rsl-rl model around :class:`ResidualSetNet` (the highway paper's architecture).

    The arguments are :class:`PolicyModel`'s, with :class:`ResidualSetNet`'s (``observation_layout``,
    ``encoder_dim``, ``hidden_dim``, ``num_residual_blocks``, ``activation``) as the core's.
    """

    def _build_core(self, input_dim: int, output_dim: int, **kwargs: object) -> nn.Module:
        return ResidualSetNet(input_dim, output_dim, **kwargs)


def _span(columns: list[int]) -> tuple[int, int] | None:
    """``(start, length)`` of consecutive ``columns``, else ``None``."""
    if columns and columns == list(range(columns[0], columns[0] + len(columns))):
        return columns[0], len(columns)
    return None


def layout_to_ranges(layout: dict[str, slice]) -> dict[str, list[int]]:
    """Convert an env's ``observation_layout`` (name -> slice) to plain ``[start, stop]`` lists."""
    out = {}
    for name, value in layout.items():
        if not isinstance(value, slice) or value.step not in (None, 1):
            raise ValueError(f"observation_layout[{name!r}] must be a contiguous slice, got {value!r}")
        out[str(name)] = [int(value.start or 0), int(value.stop)]
    return out


def _as_range(name: str, value: list[int] | tuple[int, int] | slice, input_dim: int) -> range:
    if isinstance(value, slice):
        start, stop = value.start or 0, value.stop
    else:
        if len(value) != 2:
            raise ValueError(f"observation_layout[{name!r}] must be [start, stop], got {value!r}")
        start, stop = value
    if not 0 <= int(start) < int(stop) <= input_dim:
        raise ValueError(
            f"observation_layout[{name!r}] = [{start}, {stop}) must satisfy 0 <= start < stop <= {input_dim}"
        )
    return range(int(start), int(stop))
