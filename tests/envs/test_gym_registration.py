"""``gymnasium.make("mazone/<Scenario>-v0")``: the single-agent envs registered with Gymnasium."""

import warnings

import gymnasium
import pytest
from gymnasium.utils.env_checker import check_env

import mazone  # noqa: F401 (registers the ids)
from mazone.envs.single_agent import SingleAgentEnv
from mazone.scenarios.registry import scenario_names


@pytest.mark.parametrize("scenario", scenario_names())
def test_every_scenario_is_made_by_its_gymnasium_id_and_passes_check_env(scenario):
    env = gymnasium.make(f"mazone/{scenario.title()}-v0", max_steps=30, traffic_density=0.2)
    assert isinstance(env.unwrapped, SingleAgentEnv)
    assert env.unwrapped.parallel.config.scenario == scenario
    assert env.unwrapped.parallel.config.max_steps == 30
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_ids_are_listed_and_render_mode_goes_through():
    assert {f"mazone/{s.title()}-v0" for s in scenario_names()} <= set(gymnasium.registry)
    env = gymnasium.make("mazone/Intersection-v0", render_mode="rgb_array")
    env.reset(seed=0)
    assert env.render().ndim == 3
