"""The ``warmup_s`` config key: seconds of scripted traffic flowing before the learned cars are placed."""

import pytest

import mazone
from mazone.core.world import World
from mazone.envs import intersection_v0, scenario_module
from mazone.scenarios.registry import scenario_names


def _count_advances(monkeypatch):
    calls = []
    original = World._advance
    monkeypatch.setattr(World, "_advance", lambda self, *a, **k: (calls.append(1), original(self, *a, **k))[1])
    return calls


@pytest.mark.parametrize("scenario", scenario_names())
def test_no_warmup_resets_without_driven_traffic_and_simulates_nothing(scenario, monkeypatch):
    env = scenario_module(scenario).parallel_env(num_learned=2, warmup_s=0)
    calls = _count_advances(monkeypatch)
    env.reset(seed=0)
    assert calls == []  # no simulation step at the reset (the default simulates 8 s)
    st, n_l = env.world.state, env.config.num_learned
    assert not st.alive[0, n_l:].any()  # no scripted car has entered, let alone driven
    assert (st.odometer[0, :n_l] == 0).all()
    env.step({a: env.action_space(a).sample() for a in env.agents})


def test_default_warmup_is_eight_seconds_of_traffic(monkeypatch):
    env = intersection_v0.parallel_env(num_learned=2)
    assert env.config.warmup_s == 8.0
    calls = _count_advances(monkeypatch)
    env.reset(seed=0)
    assert len(calls) == 80 and env.world.state.alive[0, 2:].any()
    calls.clear()
    intersection_v0.parallel_env(num_learned=2, warmup_s=2.5).reset(seed=0)
    assert len(calls) == 25


def test_vector_env_takes_the_warmup(monkeypatch):
    venv = mazone.vector_env("intersection", num_worlds=2, warmup_s=0.0)
    calls = _count_advances(monkeypatch)
    venv.reset(seed=0)
    assert calls == [] and not venv.world.state.alive[:, venv.config.num_learned :].any()


@pytest.mark.parametrize("bad", [-1.0, 121.0, float("nan"), "8", True])
def test_bad_warmup_names_the_key(bad):
    with pytest.raises(ValueError, match="warmup_s"):
        intersection_v0.parallel_env(warmup_s=bad)
