"""Load a driving policy: a checkpoint file, ``"scripted"`` or ``"pretrained"``.

>>> policy = load_policy("pretrained", "intersection")
>>> actions = policy.act(obs)                       # Tensor [N, F] -> Tensor actions
>>> actions = policy.act(obs_dict)                  # PettingZoo dict agent -> obs: dict of actions
>>> policy.actor(obs)                               # nn.Module: action mean [N, A] / logits [N, n]

Action formats returned by :meth:`Policy.act`: continuous action types give float actions in
[-1, 1] (``Tensor [N, A]``, or ``np.ndarray [A]`` float32 per agent); discrete action types give
action indices (``LongTensor [N]``, or an ``int`` per agent).
"""

from __future__ import annotations

from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn as nn
from rsl_rl.utils import resolve_class
from tensordict import TensorDict

from mazone.core.args import resolve_device
from mazone.policies.checkpoint import CheckpointError, read_checkpoint
from mazone.policies.networks import ACTION_MASK_GROUP


def pretrained_path(scenario: str) -> Path:
    """The checkpoint shipped for ``scenario``: ``mazone/assets/pretrained_<scenario>.pt``."""
    return Path(str(resources.files("mazone") / "assets" / f"pretrained_{scenario}.pt"))


class ActorView(nn.Module):
    """Deterministic actor as a plain module: observations ``[N, F]`` -> mean ``[N, A]`` / logits.

    Wraps a trained rsl-rl model (:class:`mazone.policies.networks.PolicyModel`); input
    normalization is included, so attributions are with respect to the raw observation.
    """

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, obs: torch.Tensor, action_mask: torch.Tensor | None = None) -> torch.Tensor:
        return self.model.actor_output(obs, action_mask)


def observation_rows(obs: Mapping[str, Any], agents: list[str]) -> tuple[np.ndarray, np.ndarray | None]:
    """Stack PettingZoo observations into ``[N, F]`` (and action masks ``[N, n]`` if given)."""
    rows, masks = [], []
    for agent in agents:
        value = obs[agent]
        if isinstance(value, Mapping):
            rows.append(np.asarray(value["observation"], dtype=np.float32))
            masks.append(np.asarray(value["action_mask"], dtype=bool))
        else:
            rows.append(np.asarray(value, dtype=np.float32))
    return np.stack(rows), (np.stack(masks) if masks else None)


class Policy:
    """A policy for the learned cars of a scenario.

    Attributes:
        scenario: The scenario it was made for.
        source: ``"scripted"``, or the checkpoint path it was loaded from.
        action_type: The engine ``action_type`` it outputs (``"continuous"``, ``"meta"``, ...).
        discrete: Whether actions are indices (categorical head).
        actor: :class:`ActorView` (``None`` for ``"scripted"``).
        model: The underlying rsl-rl actor model (``None`` for ``"scripted"``).
        checkpoint: The non-tensor checkpoint entries (``train_config``, ``iteration``, ...).

    """

    def __init__(
        self,
        scenario: str,
        source: str,
        action_type: str,
        discrete: bool,
        model: nn.Module | None = None,
        checkpoint: dict[str, Any] | None = None,
    ) -> None:
        self.scenario = scenario
        self.source = source
        self.action_type = action_type
        self.discrete = discrete
        self.model = model
        self.actor = ActorView(model).eval() if model is not None else None
        self.checkpoint = checkpoint or {}

    @property
    def is_scripted(self) -> bool:
        return self.model is None

    def check_env(self, action_type: str, obs_dim: int) -> None:
        """``ValueError`` when this policy cannot drive an env with ``action_type`` actions and
        ``obs_dim`` observations (e.g. a config override that changes them); the scripted policy
        drives any."""
        if self.model is None:
            return
        if action_type != self.action_type:
            raise ValueError(
                f"policy {self.source} outputs action_type {self.action_type!r} actions, but the env has "
                f"action_type {action_type!r} (drop the action_type override or use a matching checkpoint)"
            )
        if obs_dim != self.model.obs_dim:
            raise ValueError(
                f"policy {self.source} takes {self.model.obs_dim} observation features, but the env gives "
                f"{obs_dim} (the observation config differs from the one it was trained on)"
            )

    def act(
        self,
        obs: torch.Tensor | Mapping[str, Any],
        deterministic: bool = True,
        env: object | None = None,
        action_mask: torch.Tensor | None = None,
    ) -> torch.Tensor | dict[str, Any]:
        """Actions for a batch of observations.

        Args:
            obs: ``Tensor [N, F]`` (vector env rows) or a PettingZoo dict agent -> observation
                (an array, or ``{"observation": ..., "action_mask": ...}``).
            deterministic: Mean / most likely action if ``True``, else a sample.
            env: The env the observations come from; required for ``"scripted"`` (its
                ``scripted_actions()`` drives the learned slots).
            action_mask: bool ``[N, n]`` for a tensor batch of a discrete policy (``True`` allowed).

        """
        if isinstance(obs, Mapping):
            return self._act_dict(obs, deterministic, env)
        if self.model is None:
            if env is None or not hasattr(env, "scripted_actions"):
                raise ValueError("the 'scripted' policy needs env= (a VectorEnv with scripted_actions())")
            return env.scripted_actions()
        return self._act_tensor(obs, deterministic, action_mask)

    def _act_tensor(self, obs: torch.Tensor, deterministic: bool, action_mask: torch.Tensor | None) -> torch.Tensor:
        model = self.model
        if not isinstance(obs, torch.Tensor):
            raise ValueError(
                f"obs must be a torch.Tensor [N, {model.obs_dim}] or a dict agent -> observation "
                f"(got {type(obs).__name__}; torch.as_tensor converts an array)"
            )
        if obs.dim() != 2 or obs.shape[-1] != model.obs_dim:
            raise ValueError(f"obs must have shape [N, {model.obs_dim}], got {tuple(obs.shape)}")
        with torch.inference_mode():
            param = next(model.parameters())
            x = obs.to(device=param.device, dtype=param.dtype)
            if self.discrete:
                mask = None if action_mask is None else action_mask.to(param.device)
                logits = model.actor_output(x, mask)
                if deterministic:
                    return logits.argmax(dim=-1).to(obs.device)
                model.distribution.update(logits)
                return model.distribution.sample().argmax(dim=-1).to(obs.device)
            mean = model.actor_output(x)
            if deterministic:
                return mean.to(obs.device)
            model.distribution.update(mean)
            return model.distribution.sample().clamp(-1.0, 1.0).to(obs.device)

    def _act_dict(self, obs: Mapping[str, Any], deterministic: bool, env: object | None) -> dict[str, Any]:
        agents = list(obs)
        if self.model is None:
            raw = getattr(env, "unwrapped", env)
            if raw is None or not hasattr(raw, "scripted_actions"):
                raise ValueError("the 'scripted' policy needs env= (the PettingZoo env)")
            scripted = raw.scripted_actions()
            return {agent: scripted[agent] for agent in agents}
        if not agents:
            return {}
        rows, masks = observation_rows(obs, agents)
        mask = torch.from_numpy(masks) if masks is not None and self.discrete else None
        out = self._act_tensor(torch.from_numpy(rows), deterministic, mask).cpu().numpy()
        if self.discrete:
            return {agent: int(out[i]) for i, agent in enumerate(agents)}
        return {agent: out[i].astype(np.float32) for i, agent in enumerate(agents)}


def load_policy(spec: str, scenario: str, device: str = "cpu") -> Policy:
    """Load a policy for ``scenario`` from ``spec``.

    Args:
        spec: A checkpoint path written by ``mazone train``; ``"scripted"`` (the scripted traffic
            controller drives the learned slots); or ``"pretrained"`` (the checkpoint shipped in
            ``mazone/assets/pretrained_<scenario>.pt``).
        scenario: Scenario name; a checkpoint trained on another scenario is refused.
        device: Torch device of the network.

    Raises:
        CheckpointError: (a ``ValueError``) the file is missing, truncated, foreign, or for
            another scenario; or no pretrained checkpoint ships for ``scenario``.

    """
    dev = resolve_device(device)  # ValueError naming a bad or absent device
    if spec == "scripted":
        return Policy(scenario, "scripted", action_type="scripted", discrete=False)
    if spec == "pretrained":
        path = pretrained_path(scenario)
        if not path.is_file():
            raise CheckpointError(f"no pretrained policy ships for scenario {scenario!r} ({path})")
    else:
        path = Path(spec)
    data = read_checkpoint(path, scenario=scenario)
    try:
        model = build_actor(data, str(dev))
    except CheckpointError as exc:
        raise CheckpointError(f"checkpoint {str(path)!r}: {exc}") from None
    info = {k: v for k, v in data.items() if not k.endswith("state_dict") and k != "env_state"}
    spaces = data["spaces"]
    return Policy(
        scenario,
        str(path),
        action_type=str(spaces["action_type"]),
        discrete=bool(spaces["discrete"]),
        model=model,
        checkpoint=info,
    )


def example_observations(spaces: Mapping[str, Any], rows: int = 1) -> TensorDict:
    """Zero observation groups with the widths of ``spaces`` (to construct rsl-rl models)."""
    data = {
        "policy": torch.zeros(rows, int(spaces["obs_dim"])),
        "critic": torch.zeros(rows, int(spaces["critic_obs_dim"])),
    }
    if spaces["discrete"]:
        data[ACTION_MASK_GROUP] = torch.ones(rows, int(spaces["num_actions"]), dtype=torch.bool)
    return TensorDict(data, batch_size=[rows])


def build_actor(data: Mapping[str, Any], device: str = "cpu") -> nn.Module:
    """Rebuild the actor model of a checkpoint and load its weights (eval mode)."""
    spaces = data["spaces"]
    try:
        cls, kwargs = resolve_class(data["rsl_cfg"]["actor"])
        obs_groups = data["rsl_cfg"]["obs_groups"]
        model = cls(example_observations(spaces), obs_groups, "actor", int(spaces["num_actions"]), **kwargs)
        model.load_state_dict(data["actor_state_dict"], strict=True)
    except (KeyError, TypeError, ValueError, RuntimeError, ImportError, AttributeError) as exc:
        raise CheckpointError(f"the actor could not be rebuilt: {exc}") from None
    return model.to(device).eval()
