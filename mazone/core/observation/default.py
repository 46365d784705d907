"""The default vector observation set (the engine's :class:`~mazone.core.observation.observer.Observer`)
and the base class of the other sets."""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import numpy as np
import torch

from mazone.core.observation.observer import ObservationSpec

if TYPE_CHECKING:
    from mazone.core.actions.base import ActionAdapter
    from mazone.core.config import ScenarioConfig
    from mazone.core.protocols import WorldView


Observation = torch.Tensor | dict[str, torch.Tensor]
"""What an observation set returns per step: ``[W, L, F]``, ``[W, L, C, H, W]`` or a dict of both."""


def set_spec(
    feats: list[tuple[str, float, float]], layout: dict[str, slice], critic: tuple[str, ...]
) -> ObservationSpec:
    """An :class:`ObservationSpec` of ``(name, low, high)`` features, their layout and the critic's
    extra names."""
    names = tuple(f[0] for f in feats)
    return ObservationSpec(
        names=names,
        low=np.array([f[1] for f in feats], dtype=np.float32),
        high=np.array([f[2] for f in feats], dtype=np.float32),
        layout=layout,
        critic_names=names + critic,
    )


class ObservationSet:
    """The default vector observation; subclasses replace :meth:`_vector` or add an image.

    Attributes:
        kind: ``"vector"``, ``"image"`` or ``"dict"``.
        spec: names / ranges / layout of the vector part (or the raster channels for ``image``).
        image_shape: ``(C, H, W)`` of the raster, or ``None``.
    """

    kind = "vector"
    state_fields: ClassVar[tuple[str, ...]] = ()
    """No state: an observation is a function of the world's state."""

    def __init__(self, cfg: ScenarioConfig, world: WorldView, actions: ActionAdapter | None) -> None:
        self.cfg = cfg
        self.world = world
        self.actions = actions
        self.n_l = world.num_learned
        self.device = world.device
        self.image_shape: tuple[int, int, int] | None = None
        self._critic_extra_names = world.spec.critic_names[len(world.spec.names) :]
        with_vector = actions is not None and self.kind != "image"
        self._command = list(actions.command_features()) if with_vector else []
        """The action adapter's command features, appended to the vector as its ``"command"`` group
        (an image set has no vector part)."""
        lo = [f[1] for f in self._command]
        hi = [f[2] for f in self._command]
        self._cmd_low = torch.tensor(lo, device=self.device)
        self._cmd_scale = torch.tensor([2.0 / (b - a) for a, b in zip(lo, hi, strict=True)], device=self.device)
        self.spec = self._with_command(world.spec)

    def _with_command(self, spec: ObservationSpec) -> ObservationSpec:
        """``spec`` with the command group appended (``spec`` itself when there is none)."""
        if not self._command:
            return spec
        n = len(spec.names)
        feats = list(zip(spec.names, spec.low.tolist(), spec.high.tolist(), strict=True)) + self._command
        layout = {**spec.layout, "command": slice(n, n + len(self._command))}
        return set_spec(feats, layout, self._critic_extra_names)

    def _add_command(self, obs: torch.Tensor, raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Append the command group to normalised and raw vectors ``[W, L, F]``."""
        if not self._command:
            return obs, raw
        cmd = self.actions.command_state()
        return torch.cat([obs, self._normalize_command(cmd)], -1), torch.cat([raw, cmd], -1)

    def command_baseline(self, speed: float) -> torch.Tensor:
        """The normalised command group ``[C]`` of the "empty road" baseline: target speed
        ``speed``, no lane change (empty without a command group)."""
        cmd = torch.tensor([speed if f[0].endswith("speed") else 0.0 for f in self._command], device=self.device)
        return self._normalize_command(cmd)

    def _normalize_command(self, cmd: torch.Tensor) -> torch.Tensor:
        return ((cmd - self._cmd_low) * self._cmd_scale - 1.0).clamp(-1.0, 1.0)

    def _finish_spec(self, feats: list[tuple[str, float, float]], layout: dict[str, slice]) -> None:
        self.spec = self._with_command(set_spec(feats, layout, self._critic_extra_names))
        n = len(feats)
        self._low = torch.as_tensor(self.spec.low[:n], device=self.device)
        self._scale = torch.as_tensor(2.0 / (self.spec.high[:n] - self.spec.low[:n]), device=self.device)

    def normalize(self, raw: torch.Tensor) -> torch.Tensor:
        return ((raw - self._low) * self._scale - 1.0).clamp(-1.0, 1.0)

    def reset(self) -> None:
        """Called after the world was reset."""

    def after_step(self) -> None:
        """Called after every world step."""

    def observe(self) -> tuple[Observation, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(obs, raw [W, L, F], critic [W, L, Fc], neighbor_ids [W, L, K])``.

        ``obs`` is ``[W, L, F]`` (vector), ``[W, L, C, H, W]`` (image) or a dict of both; ``critic``
        is the full critic input (the vector observation plus the engine's privileged features).
        Without a command group ``obs`` is a view of ``critic`` (no concatenation copy).
        """
        if not self._command:
            critic, raw, ids = self.world.observe_joint()
            return critic[..., : self.spec.size], raw, critic, ids
        obs, raw, extra, ids = self.world.observe()
        obs, raw = self._add_command(obs, raw)
        return obs, raw, torch.cat([obs, extra], -1), ids


class VectorSet(ObservationSet):
    """A vector set computed from the state (:meth:`_vector` returns raw ``[W, L, F]``)."""

    def observe(self) -> tuple[Observation, torch.Tensor, torch.Tensor, torch.Tensor]:
        _, _, extra, ids = self.world.observe()
        raw = self._vector()
        obs = self.normalize(raw)
        obs, raw = self._post(obs, raw)
        obs, raw = self._add_command(obs, raw)
        return obs, raw, torch.cat([obs, extra], -1), ids

    def _vector(self) -> torch.Tensor:
        raise NotImplementedError

    def _post(self, obs: torch.Tensor, raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return obs, raw

    def _learned(self, name: str) -> torch.Tensor:
        return getattr(self.world.state, name)[:, : self.n_l]

    def _take(self, idx: torch.Tensor, name: str) -> torch.Tensor:
        t = getattr(self.world.state, name)
        return t.gather(1, idx.flatten(1)).view_as(idx)


__all__ = ["Observation", "ObservationSet", "VectorSet", "set_spec"]
