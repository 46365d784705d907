"""PettingZoo's own API tests, whole-episode determinism, spaces and bad input."""

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

from mazone.envs import highway_v0, intersection_v0, merge_v0, roundabout_v0, scenario_module
from mazone.scenarios.registry import scenario_names

CONFIGS = [
    (intersection_v0, {"num_learned": 3}),
    (intersection_v0, {"num_learned": 2, "right_of_way": "right_hand", "traffic_density": 0.3}),
    (intersection_v0, {"num_learned": 4, "respawn": True, "max_steps": 50}),
    (highway_v0, {"num_learned": 3}),
    (highway_v0, {"num_learned": 2, "lanes": 4, "respawn": True, "max_steps": 50}),
    (roundabout_v0, {"num_learned": 3}),
    (merge_v0, {"num_learned": 2, "respawn": True, "max_steps": 50}),
]


@pytest.mark.parametrize("mod,cfg", CONFIGS)
def test_parallel_api(mod, cfg):
    parallel_api_test(mod.parallel_env(**cfg), num_cycles=120)


@pytest.mark.slow
@pytest.mark.parametrize("mod,cfg", CONFIGS[:1] + CONFIGS[3:4])
def test_seed_and_aec_api(mod, cfg):
    parallel_seed_test(lambda: mod.parallel_env(**cfg), num_cycles=40)
    api_test(mod.env(**cfg), num_cycles=60)


def _rollout(env, seed, steps=150):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    trace = [sorted((k, v.tobytes()) for k, v in obs.items())]
    for _ in range(steps):
        if not env.agents:
            break
        act = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
        obs, rew, term, trunc, info = env.step(act)
        trace.append(sorted((k, v.tobytes(), rew[k], term[k], trunc[k], info[k]["event"]) for k, v in obs.items()))
    return trace


@pytest.mark.slow
@pytest.mark.parametrize("mod", [intersection_v0, highway_v0])
def test_whole_episodes_are_bit_identical_for_a_seed(mod):
    a = _rollout(mod.parallel_env(num_learned=3), seed=7)
    b = _rollout(mod.parallel_env(num_learned=3), seed=7)
    c = _rollout(mod.parallel_env(num_learned=3), seed=8)
    assert a == b
    assert a != c


@pytest.mark.parametrize("mod", [intersection_v0, highway_v0])
def test_observations_inside_box_and_infos(mod):
    env = mod.parallel_env(num_learned=4, respawn=True, max_steps=80)
    obs, infos = env.reset(seed=3)
    space = env.observation_space(env.agents[0])
    assert all(env.observation_space(a) is space for a in env.possible_agents[:10])
    assert len(env.feature_names) == space.shape[0]
    assert env.observation_layout["neighbor_0"].stop - env.observation_layout["neighbor_0"].start == 8
    seen = set(env.agents)
    for _ in range(80):
        if not env.agents:
            break
        obs, rew, term, trunc, infos = env.step({a: env.action_space(a).sample() for a in env.agents})
        for a, o in obs.items():
            assert space.contains(o) and np.isfinite(o).all()
            terms = infos[a]["reward_terms"]
            assert {"progress", "arrived", "collision", "off_road", "comfort"} <= set(terms)
            w = env.world.weights
            assert rew[a] == pytest.approx(sum(w[k] * v for k, v in terms.items()), abs=1e-5)
            assert infos[a]["event"] in (None, "collision", "off_road", "arrived", "timeout")
            assert len(infos[a]["neighbor_ids"]) == env.config.num_neighbors
        seen |= set(env.agents)
    names = sorted(seen, key=lambda n: int(n.split("_")[1]))
    assert len(names) == len(set(names))  # never revived


def test_bad_actions_raise_clear_errors():
    env = intersection_v0.parallel_env(num_learned=2)
    env.reset(seed=0)
    good = {a: np.zeros(2, np.float32) for a in env.agents}
    with pytest.raises(ValueError, match="shape"):
        env.step({**good, env.agents[0]: np.zeros(3)})
    with pytest.raises(ValueError, match="NaN"):
        env.step({**good, env.agents[0]: np.array([np.nan, 0.0])})
    with pytest.raises(ValueError, match="beyond float32"):
        env.step({**good, env.agents[0]: np.array([1e300, 0.0])})
    for bad in (np.array([True, False]), np.array([1 + 1j, 0]), ["a", "a"], [None, None]):
        with pytest.raises(ValueError, match="must be real numbers"):
            env.step({**good, env.agents[0]: bad})
    with pytest.raises(ValueError, match="not alive"):
        env.step({**good, "learned_99": np.zeros(2)})
    with pytest.raises(ValueError, match="missing"):
        env.step({env.agents[0]: np.zeros(2)})


def test_bad_config_names_key_and_range():
    with pytest.raises(ValueError, match=r"traffic_density.*\[0.0, 2.0\]"):
        intersection_v0.parallel_env(traffic_density=5.0)
    with pytest.raises(ValueError, match="unknown config key.*bogus"):
        intersection_v0.parallel_env(bogus=1)
    with pytest.raises(ValueError, match="right_of_way"):
        intersection_v0.parallel_env(right_of_way="left_hand")
    for bad in ("2", None, 0):
        with pytest.raises(ValueError, match="num_learned"):
            intersection_v0.parallel_env(num_learned=bad)
    with pytest.raises(ValueError, match="render_mode"):
        intersection_v0.parallel_env(render_mode="ansi")
    # 0 would divide IDM's desired gap by zero (NaN positions at the first reset)
    with pytest.raises(ValueError, match=r"traffic_params.comfort_acc_max.*range is \[0.01, 50.0\]"):
        intersection_v0.parallel_env(traffic_params={"comfort_acc_max": 0.0})
    # Found by an audit: these failed inside the step (float overflow, NaN, int overflow).
    for name, value in (("acc_max", 1e300), ("comfort_acc_max", 1e-300), ("lane_change_delay", 1e30)):
        with pytest.raises(ValueError, match=rf"traffic_params.{name}' = .* is out of range"):
            intersection_v0.parallel_env(traffic_params={name: value})


def test_bad_vector_env_arguments_raise_value_errors():
    import mazone

    for bad in (1.5, "2", None, True, 0):
        with pytest.raises(ValueError, match="num_worlds"):
            mazone.vector_env("intersection", num_worlds=bad)
    with pytest.raises(ValueError, match=r"num_worlds must be at most 1048576 \(got 1000000000000\)"):
        mazone.vector_env("intersection", num_worlds=10**12)  # an allocator traceback before (audit)
    with pytest.raises(ValueError, match="device"):
        mazone.vector_env("intersection", device="bogus")
    with pytest.raises(ValueError, match="render_mode"):
        mazone.vector_env("intersection", render_mode="ansi")
    assert mazone.vector_env("intersection", num_worlds=np.int64(2)).num_envs == 8


def test_render_mode_is_a_config_key(tmp_path):
    """DESIGN: every scenario accepts ``render_mode`` as a config key (a scenario file may set it;
    ``vector_env`` accepts and ignores it)."""
    import mazone
    from mazone.envs import from_config

    path = tmp_path / "s.toml"
    path.write_text('scenario = "intersection"\nrender_mode = "rgb_array"\nnum_learned = 2\n')
    env = from_config(path)
    env.reset(seed=0)
    assert env.render_mode == "rgb_array" and env.render().ndim == 3
    assert mazone.vector_env(str(path), num_worlds=2).num_envs == 4
    assert intersection_v0.parallel_env(render_mode=None).render_mode is None


def test_episode_always_ends():
    env = intersection_v0.parallel_env(num_learned=2, max_steps=30)
    env.reset(seed=0)
    for _ in range(31):
        if not env.agents:
            break
        env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert not env.agents


def test_scripted_learned_cars_arrive():
    env = intersection_v0.parallel_env(num_learned=4, traffic_density=0.05)
    env.reset(seed=1)
    events = {}
    while env.agents:
        _, _, term, trunc, infos = env.step(env.scripted_actions())
        events.update({a: infos[a]["event"] for a in term if term[a] or trunc[a]})
    assert list(events.values()).count("arrived") >= 3, events


@pytest.mark.parametrize("mod", [intersection_v0, highway_v0])
def test_observations_after_a_respawn_are_of_the_current_state(mod):
    """On a step where finished cars are replaced, every live agent's observation (and its
    neighbour ids) is of the state after the respawn: the cars that go on see the new cars, as
    the vector env's rows do."""
    env = mod.parallel_env(num_learned=4, respawn=True, max_steps=200)
    env.reset(seed=5)
    rng = np.random.default_rng(5)
    respawns = 0
    for _ in range(200):
        if not env.agents:
            break
        before = set(env.agents)
        obs, _, _, _, infos = env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents})
        if not set(env.agents) - before:
            continue
        respawns += 1
        fresh, fresh_infos = env.unwrapped._observe()
        for a in env.agents:
            np.testing.assert_array_equal(obs[a], fresh[a])
            assert infos[a]["neighbor_ids"] == fresh_infos[a]["neighbor_ids"]
    assert respawns >= 3


@pytest.mark.parametrize("scenario", scenario_names())
def test_every_registered_scenario_has_its_versioned_module(scenario):
    """``mazone.envs.<name>_v0`` exists for every registered scenario, with PettingZoo's three
    functions: ``raw_env`` the AEC env, ``env`` it wrapped, ``parallel_env`` the parallel env."""
    from pettingzoo import AECEnv, ParallelEnv
    from pettingzoo.utils.conversions import aec_to_parallel
    from pettingzoo.utils.wrappers import BaseWrapper

    from mazone.envs.aec import DrivingAECEnv

    mod = scenario_module(scenario)
    assert mod.__name__ == f"mazone.envs.{scenario}_v0" and "Version history" in mod.__doc__
    raw = mod.raw_env(num_learned=2)
    assert isinstance(raw, DrivingAECEnv) and isinstance(raw, AECEnv) and not isinstance(raw, BaseWrapper)
    wrapped = mod.env(num_learned=2)
    assert isinstance(wrapped, BaseWrapper) and isinstance(wrapped.unwrapped, ParallelEnv)
    par = mod.parallel_env(num_learned=2)
    assert isinstance(par, ParallelEnv) and par.metadata["name"] == f"mazone_{scenario}_v0"
    assert isinstance(aec_to_parallel(wrapped), type(par))  # the conversion unwraps, as PettingZoo's do
    assert raw.feature_names == wrapped.feature_names == par.feature_names
    api_test(raw, num_cycles=20)  # PettingZoo's AEC checks hold for the unwrapped env too


def test_aec_env_exposes_the_observation_metadata():
    """``env()`` (AEC) names the features as ``parallel_env()`` does (PettingZoo's conversion
    wrapper does not forward attributes on its own)."""
    aec, par = intersection_v0.env(num_learned=2), intersection_v0.parallel_env(num_learned=2)
    assert aec.feature_names == par.feature_names
    assert aec.observation_layout == par.observation_layout
    assert np.array_equal(aec.feature_low, par.feature_low) and aec.action_names == par.action_names


def test_aec_env_checks_each_action_when_it_is_given():
    """The AEC form raises on the bad action's own step (naming its agent) and keeps working."""
    aec = intersection_v0.env(num_learned=2, action_type="discrete5")
    aec.reset(seed=0)
    first = aec.agent_selection
    with pytest.raises(ValueError, match=f"action of {first} = -1 is out of range"):
        aec.step(-1)
    assert aec.agent_selection == first
    for _ in range(4):
        aec.step(1)  # valid actions go through (the bad one was never buffered)


def test_reset_seeds_are_checked():
    """Seeds: None or a non-negative integer (numpy integers too); anything else a ValueError."""
    import mazone

    env, venv = intersection_v0.parallel_env(num_learned=2), mazone.vector_env("intersection", num_worlds=2)
    a, _ = env.reset(seed=np.int64(3))
    b, _ = env.reset(seed=3)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    for bad in (-1, 1.5, "3", True, 2**64):
        with pytest.raises(ValueError, match="seed must be None or an integer"):
            env.reset(seed=bad)
        with pytest.raises(ValueError, match="seed must be None or an integer"):
            venv.reset(seed=bad)


@pytest.mark.parametrize("mod", [intersection_v0, highway_v0])
def test_pettingzoo_render_and_max_cycles_tests_pass(mod, monkeypatch):
    """PettingZoo's own ``render_test`` (every mode in ``metadata``, ``human`` included: headless
    here, through SDL's dummy driver) and ``max_cycles_test`` (``max_cycles``, PettingZoo's name for
    ``max_steps``)."""
    from pettingzoo.test import max_cycles_test, render_test

    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    render_test(lambda render_mode=None: mod.env(render_mode=render_mode))
    max_cycles_test(mod)
    env = mod.parallel_env(max_cycles=7)
    assert env.config.max_steps == 7
    with pytest.raises(ValueError, match="not both"):
        mod.parallel_env(max_cycles=7, max_steps=8)
    with pytest.raises(ValueError, match="given as 'max_cycles'"):
        mod.parallel_env(max_cycles=None)


def test_max_cycles_alias_everywhere_a_config_is_made(tmp_path):
    import mazone
    from mazone.envs import from_config

    path = tmp_path / "s.toml"
    path.write_text('scenario = "intersection"\nmax_cycles = 7\n')
    assert from_config(path).config.max_steps == 7
    assert from_config(path, max_cycles=5).config.max_steps == 5
    assert mazone.vector_env(str(path)).config.max_steps == 7
    assert mazone.vector_env("highway", max_cycles=9).config.max_steps == 9


@pytest.mark.parametrize("driver", ["no-such-driver", "dummy", "offscreen"])
def test_human_render_without_a_display_warns_and_steps_on(driver, monkeypatch):
    """No display (SDL's fallback drivers show nothing): one warning, the env steps on."""
    import warnings

    monkeypatch.setenv("SDL_VIDEODRIVER", driver)
    env = intersection_v0.parallel_env(render_mode="human")
    with pytest.warns(UserWarning, match="no display"):
        env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # warned once, not on every frame
        obs, *_ = env.step({a: np.zeros(2, np.float32) for a in env.agents})
        assert env.render() is None and len(obs) == 4
    env.close()


def test_human_envs_share_the_window_and_the_last_one_closes_it(monkeypatch):
    """Two human-mode envs draw into pygame's one window; closing one leaves the other drawing (the
    dummy driver stands in for a display here)."""
    import pygame

    import mazone.envs.driving as driving

    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setattr(driving, "NO_DISPLAY_DRIVERS", ())
    a, b = (intersection_v0.parallel_env(render_mode="human") for _ in range(2))
    for env in (a, b):
        env.reset(seed=0)
    assert pygame.display.get_surface().get_size() == (600, 600)
    a.close()
    assert pygame.display.get_init()
    b.step({n: np.zeros(2, np.float32) for n in b.agents})  # still draws
    assert pygame.display.get_surface() is not None
    b.close()
    assert not pygame.display.get_init()


def _module(scenario, **config):
    """A stand-in for the versioned module of ``scenario`` whose envs take ``config`` (PettingZoo's
    ``max_cycles_test`` builds its envs from a module)."""
    from functools import partial
    from types import SimpleNamespace

    mod = scenario_module(scenario)
    return SimpleNamespace(parallel_env=partial(mod.parallel_env, **config), env=partial(mod.env, **config))


def _pettingzoo_test_set(scenario, respawn, monkeypatch):
    """PettingZoo's whole test set (but ``performance_benchmark``) on one scenario and config."""
    from pettingzoo.test import max_cycles_test, render_test, seed_test

    mod = _module(scenario, respawn=respawn, num_learned=3)
    parallel_api_test(mod.parallel_env(max_steps=60), num_cycles=80)
    api_test(mod.env(max_steps=60), num_cycles=80)
    parallel_seed_test(lambda: mod.parallel_env(max_steps=40), num_cycles=40)
    seed_test(lambda: mod.env(max_steps=40), num_cycles=40)
    max_cycles_test(mod)
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    render_test(lambda render_mode=None: mod.env(render_mode=render_mode, max_steps=20))


@pytest.mark.parametrize("respawn", [False, True])
def test_pettingzoo_test_set_intersection(respawn, monkeypatch):
    _pettingzoo_test_set("intersection", respawn, monkeypatch)


@pytest.mark.slow
@pytest.mark.parametrize("respawn", [False, True])
@pytest.mark.parametrize("scenario", [s for s in scenario_names() if s != "intersection"])
def test_pettingzoo_test_set_every_scenario(scenario, respawn, monkeypatch):
    _pettingzoo_test_set(scenario, respawn, monkeypatch)


@pytest.mark.parametrize("scenario", scenario_names())
def test_possible_agents_are_bounded_by_the_episode(scenario):
    """With respawn, ``possible_agents`` holds the names an episode can use (one per slot and
    fastest trip), not one per slot and step; without, one per slot."""
    mod = scenario_module(scenario)
    env = mod.parallel_env(num_learned=3, respawn=True)
    steps = env.config.max_steps
    assert len(env.possible_agents) < 3 * (steps + 1) // 4
    assert len(mod.parallel_env(num_learned=3, respawn=True, max_cycles=4).possible_agents) == 3
    assert len(mod.parallel_env(num_learned=3).possible_agents) == 3


def test_an_episode_that_runs_out_of_names_ends_with_every_agent_truncated():
    """Cars that crash at once use the names up before ``max_steps``: the step that would need a
    name beyond ``possible_agents`` truncates every agent instead, and every name used is possible."""
    env = intersection_v0.parallel_env(num_learned=4, respawn=True, max_steps=200, traffic_density=1.0)
    env.reset(seed=0)
    seen, steps, last = set(env.agents), 0, {}
    while env.agents:
        hard = {a: np.array([1.0, 1.0], np.float32) for a in env.agents}  # full throttle, full lock
        _, _, term, trunc, _ = env.step(hard)
        seen |= set(env.agents) | set(term)
        steps += 1
        last = {a: term[a] or trunc[a] for a in term}
    assert steps < 200 and all(last.values())
    assert seen <= set(env.possible_agents)


@pytest.mark.parametrize("scenario", scenario_names())
def test_reset_infos_carry_the_cars_speeds(scenario):
    env = scenario_module(scenario).parallel_env(num_learned=3)
    _, infos = env.reset(seed=0)
    speeds = [infos[a]["speed"] for a in env.agents]
    assert speeds == env.world.state.speed[0, :3].tolist()
    assert all(v > 0 for v in speeds)
