"""A shield for highway-env's mutation of vehicle class attributes.

``IntersectionEnv._make_vehicles`` assigns ``DISTANCE_WANTED``, ``COMFORT_ACC_MAX`` and
``COMFORT_ACC_MIN`` on the ``IDMVehicle`` class, which changes every other highway-env in the
process; :class:`ClassAttributeShield` gives each instance its own view of those attributes.
"""

from __future__ import annotations

import contextlib
import copy
import inspect
from collections.abc import Iterator

from highway_env.vehicle.objects import RoadObject

_ClassState = dict[type, dict[str, object]]
"""Vehicle class -> its own public data attributes."""


def _vehicle_classes() -> list[type]:
    """Every class derived from highway-env's ``RoadObject`` loaded in the process (and itself)."""
    found: list[type] = [RoadObject]
    index = 0
    while index < len(found):
        for sub in found[index].__subclasses__():
            if sub not in found:
                found.append(sub)
        index += 1
    return found


def _is_plain_attribute(name: str, value: object) -> bool:
    """True for the data attributes highway-env's envs assign (``COMFORT_ACC_MAX`` etc.)."""
    if name.startswith("_"):
        return False
    return not (inspect.isroutine(value) or isinstance(value, (classmethod, staticmethod, property, type)))


def _snapshot() -> _ClassState:
    """The public data attributes defined on each vehicle class itself (not inherited)."""
    return {
        cls: {name: copy.copy(value) for name, value in vars(cls).items() if _is_plain_attribute(name, value)}
        for cls in _vehicle_classes()
    }


def _restore(state: _ClassState) -> None:
    """Make each class in ``state`` define exactly the data attributes recorded there."""
    for cls, attributes in state.items():
        current = {name for name, value in vars(cls).items() if _is_plain_attribute(name, value)}
        for name in current - attributes.keys():
            delattr(cls, name)
        for name, value in attributes.items():
            setattr(cls, name, copy.copy(value))


class ClassAttributeShield:
    """Gives one highway-env instance its own view of the vehicle class attributes.

    On entry the process-wide values are saved and the instance's last seen values applied; on
    exit the instance's values (whatever highway-env assigned) are saved and the process-wide ones
    put back.
    """

    def __init__(self) -> None:
        self._own: _ClassState | None = None

    @contextlib.contextmanager
    def active(self) -> Iterator[None]:
        """Run the ``with`` block with this instance's view of the class attributes."""
        outside = _snapshot()
        if self._own is not None:
            _restore(self._own)
        try:
            yield
        finally:
            self._own = _snapshot()
            _restore(outside)
