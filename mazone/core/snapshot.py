"""Save and restore the complete mutable state of an engine front-end (for exact training resume).

Every object that holds state declares it: its class's ``state_fields`` names the attributes whose
values change while it runs (tensors, random generators, plain values, string-keyed dicts of
those, or objects that declare their own ``state_fields``; a non-frozen dataclass without the
declaration stands for its public fields, e.g. :class:`mazone.core.state.VehicleState`).
:func:`state_dict` collects them by attribute path (``world.state.x``, ``variant.kpis.sums``);
the result holds only tensors, numbers, strings, lists and dicts, so it loads with
``torch.load(..., weights_only=True)``. :func:`load_state_dict` writes the values back into an
object built with the same config: tensors in place when shape and dtype match (tensors shared
between objects stay shared), otherwise rebound. Whatever an object derives from its state
(``reset_caches()``, a ``_cache`` dict) is dropped after a load.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from typing import Any, ClassVar, Protocol

import torch

_PLAIN = (bool, int, float, str, type(None))


class Stateful(Protocol):
    """An object whose mutable state is the attributes ``state_fields`` names."""

    state_fields: ClassVar[tuple[str, ...]]


def _fields_of(obj: object) -> tuple[str, ...]:
    """The declared state attributes of ``obj`` (a dataclass's public fields by default)."""
    declared = getattr(type(obj), "state_fields", None)
    if declared is not None:
        return tuple(declared)
    if dataclasses.is_dataclass(obj) and not type(obj).__dataclass_params__.frozen:
        return tuple(f.name for f in dataclasses.fields(obj) if not f.name.startswith("_"))
    raise TypeError(f"{type(obj).__name__} declares no state_fields")


def _is_leaf(value: object) -> bool:
    if isinstance(value, (torch.Tensor, torch.Generator, *_PLAIN)):
        return True
    return isinstance(value, dict) and all(
        isinstance(k, str) and isinstance(v, (*_PLAIN, torch.Tensor)) for k, v in value.items()
    )


def _walk(root: object, prefix: str = "") -> Iterator[tuple[str, object, str, Any]]:
    """Yield ``(path, owner, name, value)`` for the declared state reachable from ``root``."""
    for name in _fields_of(root):
        value = getattr(root, name)
        path = f"{prefix}{name}"
        if _is_leaf(value):
            yield path, root, name, value
        else:
            yield from _walk(value, path + ".")


def _owners(root: object) -> Iterator[object]:
    """``root`` and every object inside its declared state."""
    yield root
    for name in _fields_of(root):
        value = getattr(root, name)
        if not _is_leaf(value):
            yield from _owners(value)


def state_dict(root: object) -> dict[str, Any]:
    """Every declared state value reachable from ``root``, by attribute path (cloned)."""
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


def load_state_dict(root: object, state: dict[str, Any]) -> None:
    """Restore :func:`state_dict` into ``root`` (built with the same config); ``ValueError`` if the
    state does not belong to an object of that structure."""
    paths = {path: (owner, name, value) for path, owner, name, value in _walk(root)}
    missing = sorted(set(paths) - set(state))
    unknown = sorted(set(state) - set(paths))
    if missing or unknown:
        raise ValueError(
            f"engine state does not match this environment (missing {missing[:5]}, unknown {unknown[:5]}): "
            "was it saved from an environment with another config or another mazone version?"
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
    for owner in list(_owners(root)):
        reset = getattr(owner, "reset_caches", None)
        if callable(reset):  # derived values (e.g. a flattened index) of the state just loaded
            reset()
        cache = getattr(owner, "_cache", None)
        if isinstance(cache, dict):
            cache.clear()


__all__ = ["Stateful", "load_state_dict", "state_dict"]
