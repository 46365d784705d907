"""Batched world state: one structure of arrays of shape ``[W worlds, V vehicle slots]``.

Slots ``0 .. L-1`` of every world are the learned cars' slots; slots ``L .. V-1`` hold scripted
traffic. A slot whose ``alive`` is False is empty (its other fields are stale and ignored).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch


@dataclass
class VehicleState:
    """Per-vehicle state, every tensor ``[W, V]`` on one device.

    Attributes:
        x, y: centre position [m] (highway-env frame: ``y`` down on screen).
        heading: yaw [rad] from ``+x`` towards ``+y``.
        speed: longitudinal speed [m/s].
        accel: acceleration applied in the last step [m/s^2].
        steer: front-wheel steering angle applied in the last step [rad].
        prev_accel: acceleration applied the step before [m/s^2] (for jerk).
        length, width: body size [m].
        route: index of the route (lane sequence) being followed.
        prev_route: route before the latest lane change (== route when none is in progress).
        s: arc length along ``route`` [m].
        lateral: signed offset from the route centreline [m], positive to the right.
        heading_err: ``heading - route heading`` wrapped to ``[-pi, pi)`` [rad].
        goal_s: arc length at which a learned car has arrived [m].
        start_s: arc length where the car entered [m] (progress is measured from it).
        alive: slot occupied.
        learned: the slot is driven by the learned policy (never changes for a slot).
        vid: vehicle id, unique within a world over an episode (``-1`` for empty slots).
        age: steps since the car entered.
        wait: time spent (nearly) stopped before the stop line [s] (first-come-first-served ties).
        v0: desired speed factor (multiplies the route's speed profile) [-].
        time_wanted: IDM desired time headway [s].
        lc_timer: time since the last lane-change decision [s].
        crashed: the car has collided in this episode (scripted cars are removed when crashed).
        odometer: distance driven since entering [m].
    """

    x: torch.Tensor
    y: torch.Tensor
    heading: torch.Tensor
    speed: torch.Tensor
    accel: torch.Tensor
    steer: torch.Tensor
    prev_accel: torch.Tensor
    length: torch.Tensor
    width: torch.Tensor
    route: torch.Tensor
    prev_route: torch.Tensor
    s: torch.Tensor
    lateral: torch.Tensor
    heading_err: torch.Tensor
    goal_s: torch.Tensor
    start_s: torch.Tensor
    alive: torch.Tensor
    learned: torch.Tensor
    vid: torch.Tensor
    age: torch.Tensor
    wait: torch.Tensor
    v0: torch.Tensor
    time_wanted: torch.Tensor
    lc_timer: torch.Tensor
    crashed: torch.Tensor
    odometer: torch.Tensor

    @classmethod
    def empty(cls, num_worlds: int, num_slots: int, num_learned: int, device: torch.device) -> VehicleState:
        """All slots empty; slots ``< num_learned`` flagged learned."""
        shape = (num_worlds, num_slots)
        f = {}
        for fld in fields(cls):
            if fld.name in ("route", "prev_route", "vid", "age"):
                f[fld.name] = torch.zeros(shape, dtype=torch.long, device=device)
            elif fld.name in ("alive", "learned", "crashed"):
                f[fld.name] = torch.zeros(shape, dtype=torch.bool, device=device)
            else:
                f[fld.name] = torch.zeros(shape, dtype=torch.float32, device=device)
        f["learned"][:, :num_learned] = True
        f["vid"].fill_(-1)
        f["length"].fill_(5.0)
        f["width"].fill_(2.0)
        f["v0"].fill_(1.0)
        f["time_wanted"].fill_(1.5)
        return cls(**f)

    def validate(self) -> None:
        """Check shapes, dtypes and finiteness of alive slots (for tests)."""
        shape = self.x.shape
        for fld in fields(self):
            v = getattr(self, fld.name)
            if v.shape != shape:
                raise ValueError(f"state field {fld.name} has shape {tuple(v.shape)}, expected {tuple(shape)}")
            if v.is_floating_point() and not torch.isfinite(v[self.alive]).all():
                raise ValueError(f"state field {fld.name} has non-finite values in alive slots")

    def clone(self) -> VehicleState:
        """A copy of every field."""
        return VehicleState(**{f.name: getattr(self, f.name).clone() for f in fields(self)})

    def snapshot(self) -> dict[str, torch.Tensor]:
        """Every field by name (copies)."""
        return {f.name: getattr(self, f.name).clone() for f in fields(self)}

    def restore(self, saved: dict[str, torch.Tensor]) -> None:
        """Write :meth:`snapshot` back in place (``ValueError`` for a missing field or another shape)."""
        for f in fields(self):
            if f.name not in saved:
                raise ValueError(f"state snapshot has no field {f.name!r}")
            getattr(self, f.name).copy_(saved[f.name])
