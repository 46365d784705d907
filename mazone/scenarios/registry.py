"""The scenario registry: every front-end (CLI ``--scenario``, the PettingZoo modules,
:func:`mazone.vector_env`) takes its scenario names, configs and road builders from here."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass

from mazone.core.scenario import ScenarioDef
from mazone.scenarios.config import CONFIGS, ScenarioConfig


@dataclass(frozen=True)
class Scenario:
    """One registered scenario.

    Attributes:
        name: the scenario's name (``--scenario``, ``vector_env(name)``, ``<name>_v0``).
        config: its validated config class.
        module: the module whose ``build(cfg) -> ScenarioDef`` compiles its road and rules.
        summary: one line for ``--help`` and the docs.
    """

    name: str
    config: type[ScenarioConfig]
    module: str
    summary: str

    @property
    def build(self) -> Callable[[ScenarioConfig], ScenarioDef]:
        """The scenario's ``build(cfg) -> ScenarioDef``."""
        return importlib.import_module(self.module).build

    @property
    def env_module(self) -> str:
        """The versioned PettingZoo module of the scenario."""
        return f"mazone.envs.{self.name}_v0"


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario(
            "intersection",
            CONFIGS["intersection"],
            "mazone.scenarios.intersection",
            "highway-env's 4-way intersection, priority road or priority to the right",
        ),
        Scenario(
            "highway",
            CONFIGS["highway"],
            "mazone.scenarios.highway",
            "straight multi-lane highway with MOBIL lane changes",
        ),
        Scenario(
            "roundabout",
            CONFIGS["roundabout"],
            "mazone.scenarios.roundabout",
            "highway-env's roundabout, entries yield to the ring",
        ),
        Scenario(
            "merge", CONFIGS["merge"], "mazone.scenarios.merge", "highway with an on-ramp merging into the right lane"
        ),
    )
}
"""Registered scenarios by name."""


def scenario_names() -> tuple[str, ...]:
    """Names of the registered scenarios, in registration order."""
    return tuple(SCENARIOS)


def get(name: str) -> Scenario:
    """The registered scenario ``name`` (a ``ValueError`` naming the choices otherwise)."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; choose one of {list(SCENARIOS)}")
    return SCENARIOS[name]


def build_scenario(cfg: ScenarioConfig) -> ScenarioDef:
    """Compile the road, routes and rules of ``cfg``'s scenario."""
    return get(cfg.scenario).build(cfg)


__all__ = ["SCENARIOS", "Scenario", "build_scenario", "get", "scenario_names"]
