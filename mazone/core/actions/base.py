"""The base of every action type: a batch of actions validated and turned into physical commands."""

from __future__ import annotations

import math
import warnings
from dataclasses import replace
from typing import TYPE_CHECKING, Any, ClassVar

import gymnasium
import numpy as np
import torch

from mazone.core.control.steering import steering_control
from mazone.core.dynamics import limit_braking
from mazone.core.state import VehicleState

if TYPE_CHECKING:
    from mazone.core.protocols import WorldView

ACCEL_MAX = 5.0
"""Acceleration of a full continuous / gas / throttle command [m/s^2] (highway-env ``ContinuousAction``)."""
BRAKE_MAX = 8.0
"""Deceleration of a full brake command [m/s^2] (the scripted cars' ``brake_max``)."""
STEER_MAX = math.pi / 4
"""Steering angle of a full steering command [rad] (highway-env ``ContinuousAction``)."""


def learned_view(st: VehicleState, num_learned: int) -> VehicleState:
    """The learned slots of ``st`` as a ``[W, L]`` state (views, no copies)."""
    return VehicleState(**{k: v[:, :num_learned] for k, v in vars(st).items()})


def action_array(action: Any, agent: str) -> np.ndarray:
    """One PettingZoo agent's action (a number, list, numpy array or torch tensor) as a numpy
    array; ``ValueError`` naming the agent for ``None``, a meta tensor or a ragged list."""
    if isinstance(action, torch.Tensor):
        if action.is_meta:
            raise ValueError(f"action of {agent} is a meta tensor (it holds no values)")
        action = action.detach().cpu()
        if action.dtype.is_floating_point and action.dtype not in (torch.float32, torch.float64):
            action = action.float()  # numpy has no bfloat16 / float8 (float16 is exact in float32)
        action = action.numpy()
    if action is None:
        raise ValueError(f"action of {agent} is None")
    try:
        return np.asarray(action)
    except ValueError as exc:  # a ragged nested list
        raise ValueError(f"action of {agent} is not an array: {exc}") from None


class ActionAdapter:
    """Base class: a continuous ``Box`` action of ``dim`` entries in ``[low, high]``."""

    name = ""
    discrete = False
    state_fields: ClassVar[tuple[str, ...]] = ("vid", "last", "changed")
    """The adapter's per-slot state (:mod:`mazone.core.snapshot`)."""
    reverses = False
    """The action space declares reversing (up to the config's ``max_reverse_speed``); every other
    action type brakes to a stop and holds it."""

    def __init__(self, world: WorldView) -> None:
        self.world = world
        self.num_learned = world.num_learned
        self.device = world.device
        self.min_speed = -float(world.cfg.max_reverse_speed) if self.reverses else 0.0
        """The learned cars' speed floor [m/s]: no command takes a car below it."""
        self.space = self._make_space()
        self.num_actions: int | None = int(self.space.n) if isinstance(self.space, gymnasium.spaces.Discrete) else None
        self.action_dim = 1 if self.discrete else int(self.space.shape[0])
        self.vid = torch.full((world.num_worlds, world.num_learned), -2, dtype=torch.long, device=self.device)
        self.last = torch.zeros(world.num_worlds, world.num_learned, device=self.device)
        """``[W, L]`` the previous action of each car (discrete index, or its first component)."""
        self.changed = torch.zeros(world.num_worlds, world.num_learned, dtype=torch.bool, device=self.device)
        """``[W, L]`` the last action differs from the one before (maneuver-change reward term)."""
        self._cache: dict[str, Any] = {}
        """Transient (not engine state): whether the clipping warning was given, the Box bounds."""

    @property
    def box(self) -> gymnasium.spaces.Box:
        """The ``Box`` space of a continuous action type."""
        if not isinstance(self.space, gymnasium.spaces.Box):
            raise TypeError(f"action type {self.name!r} is discrete: it has no Box")
        return self.space

    def _bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The Box's ``(low, high)`` as tensors on the engine's device (cached)."""
        if "bounds" not in self._cache:
            space = self.box
            self._cache["bounds"] = (
                torch.as_tensor(space.low, device=self.device),
                torch.as_tensor(space.high, device=self.device),
            )
        return self._cache["bounds"]

    def _warn_clipped(self, where: str, stacklevel: int = 4) -> None:
        """Values outside the Box are clipped, as highway-env's ``ContinuousAction`` does; the
        first time an env sees one it says so (a policy whose raw outputs are meant to be in range
        would otherwise drive clipped without a sign)."""
        if self._cache.get("clip_warned"):
            return
        self._cache["clip_warned"] = True
        low, high = self.box.low.tolist(), self.box.high.tolist()
        warnings.warn(
            f"{where} outside the action space's bounds {low} .. {high}: clipped to them, as highway-env "
            "does (shown once per env; clip the actions yourself to silence it)",
            UserWarning,
            stacklevel=stacklevel,
        )

    def _make_space(self) -> gymnasium.Space:
        raise NotImplementedError

    def command_features(self) -> list[tuple[str, float, float]]:
        """Features ``(name, raw low, raw high)`` of the adapter's internal command state that the
        observation appends as its ``"command"`` group (none for stateless action types)."""
        return []

    def command_state(self) -> torch.Tensor | None:
        """``[W, L, len(command_features())]`` raw values of :meth:`command_features`, or ``None``."""
        return None

    # ------------------------------------------------------------------ validation
    def check_batch(self, actions: Any, rows: int) -> torch.Tensor:
        """Validate a VectorEnv batch; returns ``[rows, dim]`` float or ``[rows]`` long on the device."""
        if not isinstance(actions, torch.Tensor):
            raise ValueError(f"actions must be a torch.Tensor, got {type(actions).__name__}")
        if actions.layout != torch.strided or actions.is_meta:
            raise ValueError(
                f"actions must be a dense tensor with data, got layout {actions.layout}, device {actions.device}"
            )
        actions = actions.detach()  # the engine is not differentiable (a graph would leak into the state)
        if actions.is_floating_point() and actions.dtype not in (
            torch.float16,
            torch.bfloat16,
            torch.float32,
            torch.float64,
        ):
            actions = actions.float()  # float8 formats have few ops; their values are exact in float32
        if self.discrete:
            a = actions.reshape(rows) if tuple(actions.shape) in ((rows,), (rows, 1)) else None
            if a is None:
                raise ValueError(
                    f"{self.name} actions must have shape ({rows},) or ({rows}, 1), got {tuple(actions.shape)}"
                )
            if a.is_floating_point():
                if not bool(torch.isfinite(a).all()) or not bool((a == a.round()).all()):
                    raise ValueError(f"{self.name} actions must be integer indices (got non-integer or NaN values)")
            elif a.dtype == torch.bool or a.is_complex():
                raise ValueError(f"{self.name} actions must be an integer tensor (got {a.dtype})")
            a = a.to(self.device, torch.long)
            bad = (a < 0) | (a >= self.num_actions)
            if bool(bad.any()):
                rows_bad = bad.nonzero().flatten()[:5].tolist()
                raise ValueError(
                    f"{self.name} action index out of range [0, {self.num_actions - 1}] in rows {rows_bad}"
                )
            return a
        if tuple(actions.shape) != (rows, self.action_dim):
            raise ValueError(f"actions must have shape ({rows}, {self.action_dim}), got {tuple(actions.shape)}")
        if actions.dtype == torch.bool or actions.is_complex():
            raise ValueError(f"{self.name} actions must be a real-valued tensor (got {actions.dtype})")
        a = actions.to(self.device, torch.float32)
        low, high = self._bounds()
        if self._cache.get("clip_warned"):
            finite, outside = bool(torch.isfinite(a).all()), False
        else:  # one host sync for both
            finite, outside = torch.stack([torch.isfinite(a).all(), ((a < low) | (a > high)).any()]).tolist()
        if not finite:  # after the cast: 1e300 in float64 is inf in float32
            bad = (~torch.isfinite(a)).any(-1).nonzero().flatten()[:5].tolist()
            raise ValueError(f"actions contain NaN or inf (or values beyond float32) in rows {bad}")
        if outside:
            rows_out = ((a < low) | (a > high)).any(-1).nonzero().flatten()[:5].tolist()
            self._warn_clipped(f"actions of rows {rows_out} are")
        return a

    def check_single(self, action: Any, agent: str) -> np.ndarray:
        """Validate one PettingZoo agent's action; returns a float array ``[dim]`` or an int64 ``[1]``."""
        a = action_array(action, agent)
        if self.discrete:
            if a.size != 1 or a.ndim > 1:
                raise ValueError(f"action of {agent} must be one integer in [0, {self.num_actions - 1}], got {a!r}")
            v = a.reshape(()).item()
            if isinstance(v, float) and (not math.isfinite(v) or not float(v).is_integer()):
                raise ValueError(f"action of {agent} must be an integer index, got {v!r}")
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not 0 <= int(v) < (self.num_actions or 0):
                raise ValueError(f"action of {agent} = {v!r} is out of range [0, {self.num_actions - 1}]")
            return np.array([int(v)], dtype=np.int64)
        if a.dtype.kind not in "iuf":
            raise ValueError(f"action of {agent} must be real numbers, got {a!r} (dtype {a.dtype})")
        if a.shape != (self.action_dim,):
            raise ValueError(f"action of {agent} must have shape ({self.action_dim},), got {a.shape}")
        with np.errstate(over="ignore"):
            f = a.astype(np.float32)
        if not np.isfinite(f).all():  # after the cast: 1e300 is inf in float32
            raise ValueError(f"action of {agent} contains NaN or inf (or values beyond float32): {a.tolist()}")
        if not self._cache.get("clip_warned") and ((f < self.box.low) | (f > self.box.high)).any():
            self._warn_clipped(f"action of {agent} = {a.tolist()} is", stacklevel=5)
        return f

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget every car (call after the world was reset)."""
        self.vid.fill_(-2)
        self.sync()

    def sync(self) -> torch.Tensor:
        """Detect cars that entered since the last call; returns their mask ``[W, L]``."""
        vid = self.world.state.vid[:, : self.num_learned]
        new = vid != self.vid
        if bool(new.any()):
            self.vid.copy_(vid)
            self.last.masked_fill_(new, self._initial_last())
            self.changed &= ~new
            self._on_new(new)
        return new

    def _initial_last(self) -> float:
        return 0.0

    def _on_new(self, new: torch.Tensor) -> None:
        """Reset the per-slot controller state of the new cars ``new [W, L]``."""

    def action_mask(self) -> torch.Tensor | None:
        """``[W, L, n]`` allowed actions (``None``: every action is always allowed)."""
        return None

    # ------------------------------------------------------------------ commands
    def command(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``actions [W, L, dim]`` (float) or ``[W, L]`` (long) -> ``(accel, steer)`` ``[W, L]``;
        no acceleration takes a car below :attr:`min_speed` within the step."""
        self.sync()
        accel, steer = self._command(actions)
        w = self.world
        accel = limit_braking(w.state.speed[:, : self.num_learned], accel, w.dt, self.min_speed)
        first = actions[..., 0].float() if not self.discrete else actions.float()
        self.changed = first != self.last
        self.last = first.clone()
        return accel, steer

    def _command(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError

    def lane_steer(self, target_route: torch.Tensor) -> torch.Tensor:
        """Steering [rad] of the scripted lane controller towards the centreline of ``target_route [W, L]``."""
        w = self.world
        sub = learned_view(w.state, self.num_learned)
        pos, head = w.routes.sample(target_route, sub.s)
        lat = -(sub.x - pos[..., 0]) * torch.sin(head) + (sub.y - pos[..., 1]) * torch.cos(head)
        return steering_control(replace(sub, route=target_route), w.routes, lat, w.params)


def pedals(steer: torch.Tensor, gas: torch.Tensor, brake: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(accel [m/s^2], steer [rad])`` of full-scale steering, gas and brake commands."""
    return gas * ACCEL_MAX - brake * BRAKE_MAX, steer * STEER_MAX


__all__ = ["ACCEL_MAX", "BRAKE_MAX", "STEER_MAX", "ActionAdapter", "action_array", "learned_view", "pedals"]
