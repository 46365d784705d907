"""Save and restore the complete mutable state of an engine front-end (for exact training resume).

:func:`state_dict` walks the objects reachable from a root (a :class:`mazone.vector.VectorEnv`:
its world, vehicle state, cached controls, variant, action adapter, KPI tracker, observation set)
and collects every tensor, random-generator state and plain value by attribute path. The result
holds only tensors, numbers, strings, lists and dicts, so it loads with
``torch.load(..., weights_only=True)``. :func:`load_state_dict` writes the values back into an
object built with the same config: tensors in place when shape and dtype match (tensors shared
between objects stay shared), otherwise rebound.

Frozen dataclasses (configs, parameters) are immutable and skipped; so are caches (``_cache``,
cleared after a load, and whatever an object's ``reset_caches()`` drops).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch

_PLAIN = (bool, int, float, str, type(None))
_SKIP = {"_cache"}


def _walk(root: Any):  # noqa: ANN202
    """Yield ``(path, owner, name, value)`` for the state attributes reachable from ``root``."""
    seen: set[int] = set()
    stack: list[tuple[str, Any]] = [("", root)]
    while stack:
        prefix, obj = stack.pop(0)
        if id(obj) in seen:
            continue
        seen.add(id(obj))
        for name, value in list(vars(obj).items()):
            if name in _SKIP:
                continue
            path = f"{prefix}{name}"
            if isinstance(value, (torch.Tensor, torch.Generator)) or isinstance(value, _PLAIN):
                yield path, obj, name, value
            elif isinstance(value, dict) and all(isinstance(k, str) for k in value):
                if all(isinstance(v, (*_PLAIN, torch.Tensor)) for v in value.values()):
                    yield path, obj, name, value
            elif _is_state_object(value):
                stack.append((path + ".", value))


def _is_state_object(value: Any) -> bool:
    if not type(value).__module__.startswith("mazone.") or not hasattr(value, "__dict__"):
        return False
    if dataclasses.is_dataclass(value) and value.__dataclass_params__.frozen:  # type: ignore[attr-defined]
        return False
    return True


def state_dict(root: Any) -> dict[str, Any]:
    """Every mutable value reachable from ``root``, by attribute path (cloned)."""
    out: dict[str, Any] = {}
    for path, _, _, value in _walk(root):
        if isinstance(value, torch.Generator):
            out[path] = {"generator_state": value.get_state()}
        elif isinstance(value, torch.Tensor):
            out[path] = value.detach().clone()
        elif isinstance(value, dict):
            out[path] = {k: v.detach().clone() if isinstance(v, torch.Tensor) else v for k, v in value.items()}
        else:
            out[path] = value
    return out


def load_state_dict(root: Any, state: dict[str, Any]) -> None:
    """Restore :func:`state_dict` into ``root`` (built with the same config); ``ValueError`` if the
    state does not belong to an object of that structure."""
    paths = {path: (owner, name, value) for path, owner, name, value in _walk(root)}
    missing = sorted(set(paths) - set(state))
    unknown = sorted(set(state) - set(paths))
    if missing or unknown:
        raise ValueError(
            f"engine state does not match this environment (missing {missing[:5]}, unknown {unknown[:5]}): "
            "was it saved from an environment with another config?"
        )
    for path, (owner, name, current) in paths.items():
        saved = state[path]
        if isinstance(current, torch.Generator):
            current.set_state(saved["generator_state"])
        elif isinstance(current, torch.Tensor):
            if not isinstance(saved, torch.Tensor):
                raise ValueError(f"engine state entry {path!r} is not a tensor")
            if saved.shape == current.shape and saved.dtype == current.dtype and not current.is_inference():
                current.copy_(saved.to(current.device))
            else:
                setattr(owner, name, saved.to(current.device).clone())
        elif isinstance(current, dict):
            current.clear()
            current.update({k: v.clone() if isinstance(v, torch.Tensor) else v for k, v in saved.items()})
        else:
            setattr(owner, name, saved)
    for _, owner, _, _ in list(_walk(root)):
        reset = getattr(owner, "reset_caches", None)
        if callable(reset):  # derived values the walk does not see (e.g. a tuple of tensors)
            reset()
        cache = getattr(owner, "_cache", None)
        if isinstance(cache, dict):
            cache.clear()
