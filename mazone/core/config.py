"""Typed, frozen, validated configuration: the keys every scenario accepts and their checks.

Each scenario's own keys are declared by a subclass of :class:`ScenarioConfig` in
:mod:`mazone.scenarios.config`. Every field carries its valid range (``metadata["range"]``, inclusive) or choices
(``metadata["choices"]``) and a docstring-like ``metadata["doc"]``. Keyword arguments and TOML files
both go through :meth:`ScenarioConfig.from_dict`, which raises a ``ValueError`` naming the key and
the valid range for unknown keys or bad values.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import MISSING, dataclass, field, fields
from typing import Any, ClassVar

from mazone.core.dynamics import MAX_REVERSE_SPEED
from mazone.core.rewards.presets import PRESETS, validate_reward_spec

ACTION_TYPES = ("continuous", "steer_gas_brake", "discrete5", "discrete36", "meta", "acc", "maneuver")
"""``action_type`` choices (see :mod:`mazone.core.actions`)."""
OBSERVATIONS = ("default", "carintersect", "highway_paper", "bev", "vector+bev")
"""``observation`` choices (see :mod:`mazone.core.observation`)."""
CARINTERSECT_FEATURES = (
    "hull_position",
    "hull_angle",
    "car_speed",
    "wheels_positions",
    "track_sensor",
    "road_sensor",
    "finish_sensor",
    "cross_road_sensor",
    "collide_sensor",
    "checkpoint_sensor",
    "car_radar_1",
    "car_radar_2",
    "car_radar_3",
    "time",
)
"""Selectable feature groups of the ``carintersect`` observation (``carintersect_features``)."""
CARINTERSECT_DEFAULT = tuple(g for g in CARINTERSECT_FEATURES if g not in ("car_radar_1", "car_radar_2"))
"""Groups of the ``carintersect`` set when ``carintersect_features`` is not given (one radar)."""
REWARD_PRESETS = tuple(PRESETS)
"""``reward`` preset names (see :mod:`mazone.core.rewards.presets`)."""


def config_field(
    default: Any,
    doc: str,
    range: tuple | None = None,
    choices: tuple | None = None,  # noqa: A002
) -> Any:
    """A dataclass field with its documentation and valid range or choices in its metadata."""
    meta: dict[str, Any] = {"doc": doc}
    if range is not None:
        meta["range"] = range
    if choices is not None:
        meta["choices"] = choices
    if isinstance(default, (dict, list)):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    return field(default=default, metadata=meta)


KEY_ALIASES = {"max_cycles": "max_steps"}
"""Other names accepted for config keys: PettingZoo's ``max_cycles`` (its ``max_cycles_test``)."""


def _resolve_aliases(values: dict[str, Any], where: str) -> tuple[dict[str, Any], list[str]]:
    """``values`` with :data:`KEY_ALIASES` renamed to their keys, and the aliases used;
    ``ValueError`` when a key is given under both names."""
    used = [a for a in KEY_ALIASES if a in values]
    if not used:
        return values, used
    values = dict(values)
    for alias in used:
        key = KEY_ALIASES[alias]
        if key in values:
            raise ValueError(f"give config key {key!r} or its alias {alias!r}, not both{where}")
        values[key] = values.pop(alias)
    return values, used


def plain_number(value: Any, integer: bool = False) -> Any:
    """A numpy integer or float scalar as a Python ``int`` / ``float`` (``np.float64`` is one
    already, ``np.int64`` and ``np.float32`` are not); with ``integer`` (the value of an integer
    key), a whole-number float as ``int`` too; anything else as it is."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return value
    if not isinstance(value, (int, float)):
        value = int(value) if isinstance(value, numbers.Integral) else float(value)
    if integer and isinstance(value, float) and value.is_integer():
        return int(value)
    return value


def _is_choice(value: Any, choices: Any) -> bool:
    """``value in choices``, False where the comparison itself fails (a numpy array's truth value)."""
    try:
        return bool(value in choices)
    except (TypeError, ValueError):
        return False


def coerce_number_field(obj: Any, fld: Any) -> Any:
    """The value of the frozen dataclass ``obj``'s field ``fld`` through :func:`plain_number`
    (``integer`` where the field's default is an ``int``), stored back; returns it."""
    default = fld.default if fld.default is not MISSING else None
    integer = isinstance(default, int) and not isinstance(default, bool)
    value = plain_number(getattr(obj, fld.name), integer=integer)
    object.__setattr__(obj, fld.name, value)  # numpy scalars as int / float (frozen)
    return value


@dataclass(frozen=True)
class ScenarioConfig:
    """Keys every scenario accepts."""

    scenario: ClassVar[str] = ""

    num_learned: int = config_field(4, "learned cars per world", range=(0, 64))
    num_scripted: int = config_field(12, "scripted-traffic vehicle slots per world", range=(0, 256))
    traffic_density: float = config_field(0.12, "scripted arrivals per entry lane and second [veh/s]", range=(0.0, 2.0))
    action_type: str = config_field("continuous", "action space of learned cars", choices=ACTION_TYPES)
    max_reverse_speed: float = config_field(
        0.0,
        "fastest reverse of a learned 'continuous' car [m/s] (a negative acceleration at rest reverses up to it); "
        "every other action type, and every scripted car, brakes to a stop and never reverses",
        range=(0.0, MAX_REVERSE_SPEED),
    )
    observation: str = config_field("default", "observation feature set", choices=OBSERVATIONS)
    reward: Any = config_field(
        "default", "reward preset name, or a dict of term name -> weight (see mazone.core.rewards.presets)"
    )
    max_steps: int = config_field(600, "steps after which a learned car's episode is truncated", range=(1, 100_000))
    dt: float = config_field(0.1, "simulation and policy step [s]", range=(0.01, 1.0))
    num_neighbors: int = config_field(8, "nearest vehicles in the observation (K)", range=(1, 32))
    neighbor_radius: float = config_field(60.0, "neighbours farther than this are not observed [m]", range=(5.0, 500.0))
    lookahead_points: int = config_field(8, "route lookahead points in the observation", range=(1, 32))
    lookahead_spacing: float = config_field(4.0, "spacing of route lookahead points [m]", range=(0.5, 50.0))
    respawn: bool = config_field(
        False,
        "PettingZoo envs: a finished learned car's slot is refilled by a new agent (vector_env always respawns)",
    )
    behavior_randomization: float = config_field(
        0.1, "relative spread of scripted desired speeds and headways", range=(0.0, 0.5)
    )
    right_of_way: str = config_field(
        "priority_road",
        "intersection rule: 'priority_road' (lane priorities) or 'right_hand' (priority to the right)",
        choices=("priority_road", "right_hand"),
    )
    carintersect_features: tuple = config_field(
        CARINTERSECT_DEFAULT,
        "feature groups of the 'carintersect' observation, in order",
    )
    traffic_params: dict = config_field(
        {},
        "overrides of the scripted cars' IDM / MOBIL / lane-control constants, name -> value "
        "(fields of mazone.core.control.idm.IDMParams, e.g. politeness, comfort_acc_max, distance_wanted)",
    )
    meta_target_speeds: tuple = config_field(
        (),
        "target speeds of the 'meta' action type [m/s], increasing (highway-env's DiscreteMetaAction "
        "target_speeds); empty: highway-env's defaults, [20, 25, 30] on a 30 m/s highway (fractions "
        "of the top speed limit)",
    )
    compile: bool = config_field(
        False,
        "compile the step (dynamics, lane changes, collisions, outcome, scripted controller), the "
        "observation and the KPI update with torch.compile (inductor, scalar loops; needs a C++ "
        "compiler): several times faster for small batches such as the single-world PettingZoo env "
        "(4-5x), about 1.2-1.6x at 1,024 worlds (mazone bench), after a one-off compile when the world "
        "is built (seconds with inductor's on-disk cache, about a minute without); equal to the eager "
        "engine up to float rounding, not bit for bit",
    )
    render_mode: Any = config_field(
        None,
        "PettingZoo envs: None, 'rgb_array' (env.render() returns a top-down image) or 'human' (a pygame "
        "window); vector_env ignores it",
        choices=(None, "rgb_array", "human"),
    )
    bev_size: int = config_field(84, "side of the 'bev' raster [px]", range=(16, 256))
    bev_resolution: float = config_field(1.0, "metres per pixel of the 'bev' raster [m]", range=(0.1, 5.0))
    warmup_s: float = config_field(
        8.0,
        "time scripted traffic flows in at every reset before the learned cars are placed [s]; 0: the "
        "learned cars start on an empty road and traffic enters as the episode runs",
        range=(0.0, 120.0),
    )

    def __post_init__(self) -> None:
        feats = tuple(self.carintersect_features) if isinstance(self.carintersect_features, (list, tuple)) else ()
        if not feats or any(f not in CARINTERSECT_FEATURES for f in feats) or len(set(feats)) != len(feats):
            raise ValueError(
                f"config key 'carintersect_features' = {self.carintersect_features!r} is not valid; use a non-empty "
                f"list of distinct names from {list(CARINTERSECT_FEATURES)}"
            )
        object.__setattr__(self, "carintersect_features", feats)
        object.__setattr__(self, "meta_target_speeds", _check_target_speeds(self.meta_target_speeds))
        _check_traffic_params(self.traffic_params)
        for fld in fields(self):
            value = coerce_number_field(self, fld)
            rng = fld.metadata.get("range")
            choices = fld.metadata.get("choices")
            if fld.name == "reward":
                if isinstance(value, dict):  # numpy weights as Python numbers, as for the other keys
                    value = {k: plain_number(w) for k, w in value.items()}
                    object.__setattr__(self, "reward", value)
                validate_reward_spec(value)
                continue
            if isinstance(fld.default, bool):
                if not isinstance(value, bool):
                    raise ValueError(f"config key '{fld.name}' must be a bool (got {value!r})")
                continue
            if isinstance(fld.default, (int, float)) and not isinstance(fld.default, bool):
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise ValueError(f"config key '{fld.name}' must be a number (got {value!r})")
                if isinstance(fld.default, int) and not float(value).is_integer():
                    raise ValueError(f"config key '{fld.name}' must be an integer (got {value!r})")
                if not math.isfinite(float(value)):
                    raise ValueError(f"config key '{fld.name}' must be finite (got {value!r})")
            if rng is not None and not (rng[0] <= value <= rng[1]):
                raise ValueError(
                    f"config key '{fld.name}' = {value!r} is out of range; valid range is [{rng[0]}, {rng[1]}]"
                )
            if choices is not None and not _is_choice(value, choices):
                raise ValueError(f"config key '{fld.name}' = {value!r} is not valid; choose one of {list(choices)}")
        # (after the per-key checks: num_neighbors is a checked number here)
        radar = max((int(f[-1]) for f in feats if f.startswith("car_radar_")), default=0)
        if self.observation == "carintersect" and radar > self.num_neighbors:
            raise ValueError(
                f"config key 'num_neighbors' = {self.num_neighbors} is out of range for carintersect_features "
                f"with 'car_radar_{radar}': it needs num_neighbors >= {radar} (the radar's cars are the nearest "
                "neighbours)"
            )

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))

    @classmethod
    def from_dict(cls, values: dict[str, Any], source: str = "") -> ScenarioConfig:
        """Build a config from ``values``; unknown keys raise ``ValueError`` naming them.
        :data:`KEY_ALIASES` (``max_cycles``, PettingZoo's name) stand for their keys."""
        where = f" in {source}" if source else ""
        values, aliased = _resolve_aliases(values, where)
        if aliased:
            where += f" (given as {', '.join(repr(a) for a in aliased)}, alias of {KEY_ALIASES[aliased[0]]!r})"
        unknown = sorted(set(values) - set(cls.keys()))
        if unknown:
            raise ValueError(
                f"unknown config key(s) {unknown}{where} for scenario '{cls.scenario}'; valid keys: "
                f"{sorted(cls.keys())}"
            )
        kw = {}
        for fld in fields(cls):
            if fld.name in values:
                v = values[fld.name]
                if isinstance(fld.default, float) and isinstance(v, int) and not isinstance(v, bool):
                    v = float(v)
                if isinstance(fld.default, int) and not isinstance(fld.default, bool):
                    if isinstance(v, float) and v.is_integer():
                        v = int(v)
                kw[fld.name] = v
        try:
            return cls(**kw)
        except ValueError as exc:
            raise ValueError(f"{exc}{where}") from None

    def replace(self, **changes: Any) -> ScenarioConfig:
        changes, _ = _resolve_aliases(changes, "")
        return type(self).from_dict({**self.to_dict(), **changes})

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def describe(cls) -> dict[str, str]:
        """Key -> documentation with default and range."""
        out = {}
        for f in fields(cls):
            default = f.default if f.default is not MISSING else f.default_factory()  # type: ignore[misc]
            extra = f.metadata.get("range") or f.metadata.get("choices")
            out[f.name] = f"{f.metadata.get('doc', '')} (default {default!r}; valid {extra})"
        return out


def _check_target_speeds(value: Any) -> tuple[float, ...]:
    """``meta_target_speeds`` as a tuple of floats: empty, or 2 to 16 finite increasing speeds in
    [0, 100] m/s."""
    bad = (
        f"config key 'meta_target_speeds' = {value!r} is not valid; use an empty list (highway-env's "
        "defaults) or 2 to 16 increasing speeds in [0, 100] m/s"
    )
    if not isinstance(value, (list, tuple)):
        raise ValueError(bad)
    if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
        raise ValueError(bad)
    speeds = tuple(float(v) for v in value)
    if speeds and (
        not 2 <= len(speeds) <= 16
        or not all(math.isfinite(v) and 0.0 <= v <= 100.0 for v in speeds)
        or any(b <= a for a, b in zip(speeds, speeds[1:]))  # noqa: B905 (shifted copy)
    ):
        raise ValueError(bad)
    return speeds


def _check_traffic_params(value: Any) -> None:
    from dataclasses import fields as dc_fields

    from mazone.core.control.idm import IDMParams

    valid = sorted(f.name for f in dc_fields(IDMParams))
    if not isinstance(value, dict):
        raise ValueError(f"config key 'traffic_params' must be a table of name -> number; valid names: {valid}")
    unknown = sorted(set(value) - set(valid))
    if unknown:
        raise ValueError(f"config key 'traffic_params' has unknown name(s) {unknown}; valid names: {valid}")
    for k, v in value.items():
        v = plain_number(v)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
            raise ValueError(f"config key 'traffic_params.{k}' must be a finite number (got {v!r})")
        low, high = TRAFFIC_PARAM_RANGES.get(k, (0.0, 1e6))
        if not low <= float(v) <= high:
            raise ValueError(f"config key 'traffic_params.{k}' = {v!r} is out of range; valid range is [{low}, {high}]")


TRAFFIC_PARAM_RANGES: dict[str, tuple[float, float]] = {
    "acc_max": (0.0, 50.0),
    "brake_max": (0.0, 50.0),
    # IDM's desired gap divides by sqrt(comfort_acc_max * -comfort_acc_min): both bounded away from 0
    "comfort_acc_max": (0.01, 50.0),
    "comfort_acc_min": (-50.0, -0.01),
    "distance_wanted": (0.0, 100.0),
    "delta": (0.0, 20.0),
    "tau_pursuit": (0.0, 10.0),
    "kp_lateral": (0.0, 100.0),
    "kp_heading": (0.0, 100.0),
    "max_steering": (0.0, math.pi / 2),
    "politeness": (0.0, 10.0),
    "lane_change_min_gain": (0.0, 50.0),
    "lane_change_max_braking": (0.0, 50.0),
    "lane_change_delay": (0.0, 3600.0),
    "stop_margin": (0.0, 100.0),
    "gap_margin": (0.0, 60.0),
    "yield_horizon": (0.0, 600.0),
    "emergency_horizon": (0.0, 60.0),
    "emergency_margin": (0.0, 20.0),
    "emergency_min_speed": (0.0, 50.0),
}
"""Valid ``traffic_params`` values (:class:`mazone.core.control.idm.IDMParams`; SI units): physical
bounds, generous around highway-env's values (an acceleration of 1e300 or a delay of 1e30 s
failed only inside the step)."""


def route_kinds(value: Any, valid: tuple[str, ...]) -> tuple[str, ...]:
    """The ``routes`` key: a non-empty list / tuple of distinct kinds out of ``valid``."""
    routes = tuple(value) if isinstance(value, (list, tuple)) else ()
    if not routes or any(r not in valid for r in routes) or len(set(routes)) != len(routes):
        raise ValueError(f"config key 'routes' = {value!r} is not valid; use a non-empty subset of {list(valid)}")
    return routes


__all__ = [
    "ACTION_TYPES",
    "KEY_ALIASES",
    "OBSERVATIONS",
    "REWARD_PRESETS",
    "TRAFFIC_PARAM_RANGES",
    "ScenarioConfig",
    "coerce_number_field",
    "config_field",
    "plain_number",
    "route_kinds",
]
