"""Scenario rules (:class:`mazone.core.scenario.ScenarioRule`) reach the step through the world:
the roundabout's ring yield holds an entering car while a circulating car comes."""

import torch

from mazone.core.scenario import ScenarioDef, ScenarioRule
from mazone.core.world import World
from mazone.scenarios.config import make_config
from mazone.scenarios.registry import build_scenario


def test_only_the_roundabout_declares_a_rule():
    for name in ("intersection", "highway", "merge", "roundabout"):
        sd = build_scenario(make_config(name))
        assert isinstance(sd, ScenarioDef)
        assert len(sd.rules) == (name == "roundabout")
        assert all(isinstance(r, ScenarioRule) for r in sd.rules)


def test_a_world_of_another_scenario_is_refused():
    import pytest

    with pytest.raises(ValueError, match="does not match"):
        World(make_config("highway"), 1, scenario=build_scenario(make_config("intersection")))


def test_the_world_applies_the_ring_yield_after_its_step():
    cfg = make_config("roundabout", num_learned=0, num_scripted=2, traffic_density=0.0)
    w = World(cfg, 1, seed=0, scenario=build_scenario(cfg))
    w.reset(seed=0, warmup_s=0.0)
    (ring,) = w.scenario.rules
    stop = float(w.routes.stop_s[0])
    w.spawner.place_rows(
        torch.tensor([0, 0]),
        torch.tensor([0, 1]),
        torch.ones(2, dtype=torch.bool),
        torch.tensor([0, 13]),
        torch.tensor([stop - 8.0, float(ring.pass_s[0, 13]) - 15.0]),
        torch.tensor([4.0, 8.0]),
        torch.ones(2),
        torch.full((2,), 1.5),
        None,
    )
    w.step(torch.zeros(1, 0), torch.zeros(1, 0))
    # The entering car (slot 0) holds for the circulating one: marked, and braking to its line.
    assert bool(w.must_yield[0, 0]) and not bool(w.must_yield[0, 1])
    assert w.ctl.must_yield is w.must_yield
    accel, hold = ring.apply(w.state, w.routes, w.params, torch.full((1, 2), 3.0), w.dt)
    assert bool(hold[0, 0]) and float(accel[0, 0]) < 3.0 and float(accel[0, 1]) == 3.0
