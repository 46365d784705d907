"""The scenarios' configs: each scenario's own keys on top of :class:`mazone.core.config.ScenarioConfig`,
and the functions that build a config from keyword arguments or a TOML file."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from mazone.core.config import ScenarioConfig, config_field, route_kinds
from mazone.tomlfile import read_toml


@dataclass(frozen=True)
class IntersectionConfig(ScenarioConfig):
    """The 4-way intersection of highway-env's ``IntersectionEnv`` (100 m approaches, 10 m/s)."""

    scenario: ClassVar[str] = "intersection"
    routes: tuple = config_field(
        ("right", "straight", "left"),
        "route kinds in play for every entry",
        choices=None,
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "routes", route_kinds(self.routes, ("right", "straight", "left")))


@dataclass(frozen=True)
class HighwayConfig(ScenarioConfig):
    """A straight multi-lane highway (highway-env ``RoadNetwork.straight_road_network``)."""

    scenario: ClassVar[str] = "highway"
    num_scripted: int = config_field(40, "scripted-traffic vehicle slots per world", range=(0, 256))
    traffic_density: float = config_field(0.6, "scripted arrivals per lane and second [veh/s]", range=(0.0, 2.0))
    lanes: int = config_field(3, "number of lanes", range=(1, 8))
    speed_limit: float = config_field(30.0, "speed limit [m/s]", range=(5.0, 50.0))
    road_length: float = config_field(600.0, "length of the road [m]", range=(100.0, 5000.0))
    trip_length: float = config_field(300.0, "distance a learned car drives to arrive [m]", range=(20.0, 4000.0))
    max_steps: int = config_field(300, "steps after which a learned car's episode is truncated", range=(1, 100_000))

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.trip_length > self.road_length - 40.0:
            raise ValueError(
                f"config key 'trip_length' = {self.trip_length} is out of range; valid range is "
                f"[20.0, road_length - 40 = {self.road_length - 40.0}]"
            )


@dataclass(frozen=True)
class RoundaboutConfig(ScenarioConfig):
    """highway-env's roundabout (``RoundaboutEnv``): ring of radius 24 m, four 170 m access roads."""

    scenario: ClassVar[str] = "roundabout"
    num_scripted: int = config_field(16, "scripted-traffic vehicle slots per world", range=(0, 256))
    traffic_density: float = config_field(0.05, "scripted arrivals per entry and second [veh/s]", range=(0.0, 2.0))
    routes: tuple = config_field(("right", "straight", "left", "u_turn"), "exits learned cars take (route kinds)")

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "routes", route_kinds(self.routes, ("right", "straight", "left", "u_turn")))


@dataclass(frozen=True)
class MergeConfig(ScenarioConfig):
    """highway-env's merge (``MergeEnv``): a two-lane highway and an on-ramp joining from the right."""

    scenario: ClassVar[str] = "merge"
    num_scripted: int = config_field(24, "scripted-traffic vehicle slots per world", range=(0, 256))
    traffic_density: float = config_field(
        0.3, "scripted arrivals per lane (and on the ramp) and second [veh/s]", range=(0.0, 2.0)
    )
    speed_limit: float = config_field(30.0, "speed limit [m/s]", range=(5.0, 50.0))
    max_steps: int = config_field(300, "steps after which a learned car's episode is truncated", range=(1, 100_000))


CONFIGS: dict[str, type[ScenarioConfig]] = {
    "intersection": IntersectionConfig,
    "highway": HighwayConfig,
    "roundabout": RoundaboutConfig,
    "merge": MergeConfig,
}


def make_config(scenario: str, **values: Any) -> ScenarioConfig:
    """Validated config for ``scenario`` from keyword arguments."""
    if scenario not in CONFIGS:
        raise ValueError(f"unknown scenario {scenario!r}; choose one of {sorted(CONFIGS)}")
    return CONFIGS[scenario].from_dict(values)


TOML_SECTIONS = ("config", "traffic", "agents", "variant")
"""Tables of a scenario file whose keys are config keys (grouping only); ``[traffic.params]`` is
``traffic_params``."""


def load_toml(path: str | Path) -> tuple[str, ScenarioConfig]:
    """Read a TOML scenario file: a ``scenario = "..."`` key plus config keys, at the top level or in
    the tables of :data:`TOML_SECTIONS` (e.g. ``[traffic]`` ``num_scripted``, ``traffic_density``,
    ``behavior_randomization``, ``[traffic.params]`` IDM / MOBIL constants; ``[agents]``
    ``num_learned``, ``routes``; ``[variant]`` ``action_type``, ``observation``, ``reward``).
    Errors name the file, the key and the valid values."""
    path = Path(path)
    data = read_toml(path, "scenario file")
    scenario = data.pop("scenario", None)
    if scenario is None:
        raise ValueError(f"scenario file {path} has no 'scenario' key; valid values: {sorted(CONFIGS)}")
    if scenario not in CONFIGS:
        raise ValueError(f"scenario file {path}: key 'scenario' = {scenario!r}; valid values: {sorted(CONFIGS)}")
    values: dict[str, Any] = {}
    for section in TOML_SECTIONS:
        table = data.pop(section, {})
        if not isinstance(table, dict):
            raise ValueError(f"scenario file {path}: '{section}' must be a table of config keys")
        if section == "traffic" and "params" in table:
            values["traffic_params"] = table.pop("params")
        for k, v in table.items():
            if k in values:
                raise ValueError(f"scenario file {path}: key '{k}' is given twice")
            values[k] = v
    for k, v in data.items():
        if k in values:
            raise ValueError(f"scenario file {path}: key '{k}' is given twice")
        values[k] = v
    for key in ("routes", "carintersect_features"):
        if key in values and isinstance(values[key], list):
            values[key] = tuple(values[key])
    return scenario, CONFIGS[scenario].from_dict(values, source=str(path))


__all__ = [
    "CONFIGS",
    "HighwayConfig",
    "IntersectionConfig",
    "MergeConfig",
    "RoundaboutConfig",
    "ScenarioConfig",
    "load_toml",
    "make_config",
]
