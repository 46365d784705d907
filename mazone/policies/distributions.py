"""Action distributions for rsl-rl models.

rsl-rl 5.x ships Gaussian and Beta distributions only. :class:`MaskedCategorical` adds a categorical
distribution over ``n`` discrete actions with an optional boolean action mask. It is selected in a
model's ``distribution_cfg`` as::

    {"class_name": "mazone.policies.distributions:MaskedCategorical"}

Encoding: rsl-rl stores actions in a float buffer of shape ``[num_envs, num_actions]``, so a
discrete action is carried as a **one-hot** vector of length ``n`` (``num_actions = n``). The
adapter turns it into an index with ``argmax`` before stepping the engine. A one-hot row is
exactly what :meth:`MaskedCategorical.sample` and :meth:`MaskedCategorical.deterministic_output`
return.

Masking: ``mask[i, a] = True`` means action ``a`` is allowed in row ``i``. Disallowed logits are
replaced by the smallest finite float before normalization, so their probability is exactly zero:
they are never sampled, never chosen by ``argmax``, and contribute exactly zero to the entropy and
to the KL divergence. Every row must allow at least one action.
"""

from __future__ import annotations

import torch
import torch.nn as nn
from rsl_rl.modules.distribution import Distribution
from torch.distributions import Categorical


def apply_action_mask(logits: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Return ``logits`` with disallowed actions set to the smallest finite float.

    Args:
        logits: Unnormalized log-probabilities, shape ``[..., n]``.
        mask: Boolean tensor broadcastable to ``logits`` (``True`` = allowed), or ``None``
            (all allowed).

    Raises:
        ValueError: if ``mask`` is not boolean, has the wrong last dimension, or a row allows
            no action.

    """
    if mask is None:
        return logits
    if mask.dtype != torch.bool:
        raise ValueError(f"action mask must be a bool tensor, got dtype {mask.dtype}")
    if mask.shape[-1] != logits.shape[-1]:
        raise ValueError(f"action mask has {mask.shape[-1]} actions, the logits have {logits.shape[-1]}")
    if not bool(mask.any(dim=-1).all()):
        raise ValueError("action mask: every row must allow at least one action")
    return logits.masked_fill(~mask, torch.finfo(logits.dtype).min)


class MaskedCategorical(Distribution):
    """Categorical distribution over ``output_dim`` actions with optional action masking.

    The model's last layer outputs ``output_dim`` logits (``input_dim == output_dim``); samples and
    deterministic outputs are one-hot float rows of width ``output_dim``.
    """

    def __init__(self, output_dim: int, init_gain: float = 0.01) -> None:
        """Create the distribution.

        Args:
            output_dim: Number of discrete actions ``n`` (>= 2).
            init_gain: Orthogonal-init gain of the logits layer; small values give a near-uniform
                initial policy (> 0).

        """
        if int(output_dim) < 2:
            raise ValueError(f"output_dim (number of actions) must be >= 2, got {output_dim}")
        if not init_gain > 0:
            raise ValueError(f"init_gain must be > 0, got {init_gain}")
        super().__init__(int(output_dim))
        self.init_gain = float(init_gain)
        self._distribution: Categorical | None = None

    def update(self, mlp_output: torch.Tensor, mask: torch.Tensor | None = None) -> None:
        """Set the distribution from logits ``[..., n]`` and an optional bool mask ``[..., n]``."""
        logits = apply_action_mask(mlp_output, mask)
        self._distribution = Categorical(logits=logits, validate_args=False)

    def sample(self) -> torch.Tensor:
        """Draw one action per row, returned one-hot ``[..., n]`` (float)."""
        index = self._dist.sample()
        return nn.functional.one_hot(index, self.output_dim).to(self._dist.logits.dtype)

    def deterministic_output(self, mlp_output: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """The most likely allowed action, one-hot ``[..., n]`` (float)."""
        index = apply_action_mask(mlp_output, mask).argmax(dim=-1)
        return nn.functional.one_hot(index, self.output_dim).to(mlp_output.dtype)

    def as_deterministic_output_module(self) -> nn.Module:
        """Export-friendly module: logits -> one-hot argmax (no mask input)."""
        return _OneHotArgmax(self.output_dim)

    @property
    def input_dim(self) -> int:
        """Number of logits the model must produce (= number of actions)."""
        return self.output_dim

    @property
    def probs(self) -> torch.Tensor:
        """Action probabilities ``[..., n]`` (exactly zero for masked actions)."""
        return self._dist.probs

    @property
    def mean(self) -> torch.Tensor:
        """Expected one-hot action, i.e. the probabilities ``[..., n]``."""
        return self._dist.probs

    @property
    def std(self) -> torch.Tensor:
        """Standard deviation of each one-hot component, ``sqrt(p (1 - p))``, shape ``[..., n]``."""
        p = self._dist.probs
        return torch.sqrt(p * (1.0 - p))

    @property
    def entropy(self) -> torch.Tensor:
        """Entropy per row ``[...]`` in nats."""
        return self._dist.entropy()

    @property
    def params(self) -> tuple[torch.Tensor, ...]:
        """``(normalized log-probabilities,)``, ``[..., n]``; masked entries are ~finfo.min."""
        return (self._dist.logits,)

    def log_prob(self, outputs: torch.Tensor) -> torch.Tensor:
        """Log-probability ``[...]`` of one-hot actions ``[..., n]`` (the index is their argmax)."""
        return self._dist.log_prob(outputs.argmax(dim=-1))

    def kl_divergence(self, old_params: tuple[torch.Tensor, ...], new_params: tuple[torch.Tensor, ...]) -> torch.Tensor:
        """KL(old || new) per row ``[...]`` of two categoricals given by their log-probabilities."""
        old = Categorical(logits=old_params[0], validate_args=False)
        new = Categorical(logits=new_params[0], validate_args=False)
        return torch.distributions.kl_divergence(old, new)

    def init_mlp_weights(self, mlp: nn.Module) -> None:
        """Orthogonal init of the last linear layer, gain ``init_gain`` (near-uniform policy)."""
        last = [m for m in mlp.modules() if isinstance(m, nn.Linear)][-1]
        nn.init.orthogonal_(last.weight, gain=self.init_gain)
        nn.init.zeros_(last.bias)

    @property
    def _dist(self) -> Categorical:
        if self._distribution is None:
            raise RuntimeError("MaskedCategorical.update() must be called before it is used")
        return self._distribution


class _OneHotArgmax(nn.Module):
    """Logits ``[..., n]`` -> one-hot argmax ``[..., n]``; TorchScript / ONNX friendly."""

    def __init__(self, num_actions: int) -> None:
        super().__init__()
        self.num_actions = num_actions

    def forward(self, logits: torch.Tensor) -> torch.Tensor:
        index = logits.argmax(dim=-1)
        return nn.functional.one_hot(index, self.num_actions).to(logits.dtype)
