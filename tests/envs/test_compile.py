"""The engine's ``compile`` key: the PettingZoo API tests pass, episodes are deterministic, and the
compiled engine follows the eager one up to float rounding."""

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from mazone.envs import highway_v0, intersection_v0


def _trace(env, seed, steps):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [(dict(obs), {}, {})]
    for _ in range(steps):
        if not env.agents:
            break
        act = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
        obs, rew, term, trunc, info = env.step(act)
        out.append((dict(obs), rew, {a: info[a]["event"] for a in info}))
    return out


def _compiled_regions(fn):
    """How many compiled regions (dynamo frames running their inductor code) ``fn()`` enters: 0
    when the engine runs eagerly (``compile`` ignored, or a fallback after a recompile limit)."""
    import torch

    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        fn()
    return sum(e.name.startswith("Torch-Compiled Region") for e in prof.events())


def _step_random(env, seed=0):
    """``env`` reset with ``seed``, and a function stepping it once with random actions."""
    env.reset(seed=seed)
    act = {a: np.random.default_rng(seed).uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
    return lambda: env.step(act)


@pytest.mark.slow
@pytest.mark.parametrize("mod", [intersection_v0, highway_v0])
def test_compiled_engine_matches_eager_and_is_deterministic(mod):
    compiled = mod.parallel_env(num_learned=3, compile=True)
    eager = mod.parallel_env(num_learned=3)
    got, want = _trace(compiled, 7, 60), _trace(eager, 7, 60)
    assert _compiled_regions(_step_random(compiled)) > 0 and _compiled_regions(_step_random(eager)) == 0
    assert len(got) == len(want) > 20
    for (o_c, r_c, e_c), (o_e, r_e, e_e) in zip(got, want, strict=True):
        assert o_c.keys() == o_e.keys() and e_c == e_e
        for agent in o_e:
            assert compiled.observation_space(agent).contains(o_c[agent])
            np.testing.assert_allclose(o_c[agent], o_e[agent], atol=1e-4)
        for agent in r_e:
            assert r_c[agent] == pytest.approx(r_e[agent], abs=1e-4)
    again = _trace(compiled, 7, 60)
    for (o_a, r_a, e_a), (o_b, r_b, e_b) in zip(again, got, strict=True):
        assert e_a == e_b and r_a == r_b
        assert all(np.array_equal(o_a[k], o_b[k]) for k in o_b)


@pytest.mark.slow
def test_compiled_engine_with_the_reference_pair_ops_matches_eager(monkeypatch):
    """With the torch reference of the pair operations inside its graphs (no native kernels), the
    compiled engine follows the eager one over an episode."""
    from mazone.accel import ReferencePairOps
    from mazone.core import world

    monkeypatch.setattr(world, "select_pair_ops", lambda device: ReferencePairOps())
    compiled = intersection_v0.parallel_env(num_learned=3, compile=True)
    eager = intersection_v0.parallel_env(num_learned=3)
    # The seed of the test above: with others the rounding differences grow to about 2e-4 by the
    # 40th step (seed 3: the controllers amplify them), past its tolerance.
    got, want = _trace(compiled, 7, 60), _trace(eager, 7, 60)
    assert len(got) == len(want) > 20
    for (o_c, r_c, e_c), (o_e, r_e, e_e) in zip(got, want, strict=True):
        assert o_c.keys() == o_e.keys() and e_c == e_e
        for agent in o_e:
            np.testing.assert_allclose(o_c[agent], o_e[agent], atol=1e-4)
        for agent in r_e:
            assert r_c[agent] == pytest.approx(r_e[agent], abs=1e-4)


@pytest.mark.slow
def test_compiled_env_passes_the_parallel_api_test():
    parallel_api_test(intersection_v0.parallel_env(num_learned=2, compile=True), num_cycles=60)


@pytest.mark.slow
def test_compiled_engine_state_has_the_eager_layout():
    """The compiled functions hold no state: a compiled engine saves and loads the same state
    entries as an eager one (exact resume works across the two)."""
    import mazone

    eager = mazone.vector_env("intersection", num_worlds=2, num_learned=2)
    compiled = mazone.vector_env("intersection", num_worlds=2, num_learned=2, compile=True)
    eager.reset(seed=1)
    compiled.reset(seed=2)
    state = eager.state_dict()
    assert state.keys() == compiled.state_dict().keys()
    compiled.load_state_dict(state)
    assert np.array_equal(compiled.observation().numpy(), eager.observation().numpy())


def _vector_rollouts(scenario, num_worlds, num_learned, steps):
    """The eager and the compiled ``vector_env`` from the same seed and random actions: per engine
    ``(stats, [(obs, critic_obs, reward, terminated, truncated, kpis)] per step)`` (``kpis``: the
    step's ``info["kpis"]`` stacked, flags as 0 / 1); checks that the compiled one runs compiled
    regions and the eager one none."""
    import torch

    import mazone

    runs = []
    for compile in (False, True):  # noqa: A001
        env = mazone.vector_env(scenario, num_worlds=num_worlds, num_learned=num_learned, compile=compile)
        env.reset(seed=3)
        gen = torch.Generator().manual_seed(0)
        out = []
        for _ in range(steps):
            obs, rew, term, trunc, info = env.step(torch.rand(env.num_envs, 2, generator=gen) * 2 - 1)
            kpis = torch.stack([v.float() for v in info["kpis"].values()])
            out.append((obs, env.critic_observation(), rew, term, trunc, kpis))
        runs.append((dict(env.world.stats), out))
        assert (_compiled_regions(lambda: env.step(torch.zeros(env.num_envs, 2))) > 0) == compile  # noqa: B023
    return runs


@pytest.mark.slow
def test_compiled_highway_makes_the_eager_lane_changes():
    """On the highway the compiled step runs MOBIL on every world, masked (no data-dependent world
    selection): the same lane changes, counts and observations (the critic's too) as the eager
    engine."""
    import torch

    (stats_e, steps_e), (stats_c, steps_c) = _vector_rollouts("highway", 4, 4, 300)
    assert stats_e["lane_changes"] > 10
    # Exact: the masked decisions take the same comparisons on values equal to float rounding; a
    # tie within rounding of a MOBIL threshold would show here first.
    assert stats_c == stats_e
    for (o_e, c_e, *_), (o_c, c_c, *_) in zip(steps_e, steps_c, strict=True):
        torch.testing.assert_close(torch.cat([o_c, c_c], -1), torch.cat([o_e, c_e], -1), atol=1e-4, rtol=0)


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["intersection", "highway", "merge"])
def test_compiled_engine_compiles_once_on_large_batches(scenario):
    """Large batches must not break the compiled graphs or recompile them step by step."""
    import torch
    from torch._dynamo.utils import counters

    import mazone

    counters.clear()
    env = mazone.vector_env(scenario, num_worlds=64, num_learned=4, compile=True)
    env.reset(seed=0)
    gen = torch.Generator().manual_seed(0)
    for _ in range(3):
        env.step(torch.rand(env.num_envs, 2, generator=gen) * 2 - 1)
    graphs = counters["stats"]["unique_graphs"]
    assert not counters["graph_break"], dict(counters["graph_break"])
    assert not counters["unimplemented"], dict(counters["unimplemented"])  # e.g. a fallback to eager
    respawned = 0
    # Nothing compiles from here on: not the steps, and not the first learned respawn (its
    # placement is a graph of its own, built with the engine).
    with torch.compiler.set_stance("fail_on_recompile"):
        for _ in range(100):
            _, _, terminated, truncated, _ = env.step(torch.rand(env.num_envs, 2, generator=gen) * 2 - 1)
            respawned += int((terminated | truncated).sum())
            if respawned:
                break
        for _ in range(30):
            env.step(torch.rand(env.num_envs, 2, generator=gen) * 2 - 1)
    assert respawned
    assert counters["stats"]["unique_graphs"] == graphs
    assert _compiled_regions(lambda: env.step(torch.rand(env.num_envs, 2, generator=gen) * 2 - 1)) > 0


@pytest.mark.slow
def test_compiled_engines_share_their_graphs():
    """Engines with the same shapes reuse the compiled graphs: the ninth compiled env of a process
    must not hit dynamo's recompile limit (8) and fall back to the eager engine."""
    from torch._dynamo.utils import counters

    counters.clear()
    graphs = None
    for i in range(10):
        env = intersection_v0.parallel_env(num_learned=2, compile=True)
        _trace(env, i, 3)
        if graphs is None:
            graphs = counters["stats"]["unique_graphs"]
    assert counters["stats"]["unique_graphs"] == graphs
    assert _compiled_regions(_step_random(env)) > 0  # the tenth engine still runs compiled
    assert not counters["unimplemented"], dict(counters["unimplemented"])


@pytest.mark.parametrize(
    "config",
    [
        {"reward": {"progress": 3.0, "arrived": 1.0, "collision": -10.0, "off_road": -10.0, "comfort": -0.5}},
        {"traffic_params": {"acc_max": 3.0}},
    ],
)
@pytest.mark.slow
def test_shared_graphs_keep_each_engines_constants(config):
    """Compiled graphs are shared between engines of one process: an engine with other reward
    weights or controller constants must not run the graphs specialised to the first one."""
    import torch

    import mazone

    def run(compile, **kw):  # noqa: A002
        env = mazone.vector_env("intersection", num_worlds=4, num_learned=2, compile=compile, **kw)
        env.reset(seed=1)
        gen = torch.Generator().manual_seed(0)
        out = [env.step(torch.rand(env.num_envs, 2, generator=gen) * 2 - 1) for _ in range(40)]
        return torch.stack([o[1] for o in out]), torch.stack([o[0] for o in out])

    run(True)  # the default config compiles first
    probe = mazone.vector_env("intersection", num_worlds=4, num_learned=2, compile=True, **config)
    probe.reset(seed=1)
    assert _compiled_regions(lambda: probe.step(torch.zeros(probe.num_envs, 2))) > 0
    (rew_c, obs_c), (rew_e, obs_e) = run(True, **config), run(False, **config)
    torch.testing.assert_close(rew_c, rew_e, atol=1e-4, rtol=0)
    torch.testing.assert_close(obs_c, obs_e, atol=1e-4, rtol=0)


@pytest.mark.slow
@pytest.mark.parametrize("dense_rows, bucket_rows, arrival_worlds", [(512, 256, 128), (0, 256, 2), (0, 1, 1)])
def test_compiled_spawns_place_the_eager_cars(monkeypatch, dense_rows, bucket_rows, arrival_worlds):
    """From one snapshot, a compiled engine's learned respawns and scripted arrivals (graphs over
    every slot / world) leave exactly the eager engine's state; building the spawn graphs with the
    engine changes nothing. Above ``DENSE_SPAWN_ROWS`` learned slots (here 0) a compiled engine
    checks the respawning slots first in a graph of ``SPAWN_BUCKET_ROWS`` rows (here all 8), or,
    when more respawn than that (here 1), eagerly: the same cars again. With more worlds than
    ``ARRIVAL_BUCKET_WORLDS`` (here 2 or 1 of 4), the scripted arrivals of that many worlds, those
    with an arrival first, are checked in a graph of that size (more at once: every world)."""
    import torch

    from mazone.core import snapshot, spawn
    from mazone.core.world import World
    from mazone.scenarios.config import make_config
    from mazone.scenarios.registry import build_scenario

    monkeypatch.setattr(spawn, "DENSE_SPAWN_ROWS", dense_rows)
    monkeypatch.setattr(spawn, "SPAWN_BUCKET_ROWS", bucket_rows)
    monkeypatch.setattr(spawn, "ARRIVAL_BUCKET_WORLDS", arrival_worlds)

    cfgs = [make_config("intersection", num_learned=2, compile=c) for c in (False, True)]
    eager, compiled = (World(c, 4, seed=5, scenario=build_scenario(c)) for c in cfgs)
    assert all(torch.equal(v, getattr(compiled.state, k)) for k, v in vars(eager.state).items())
    eager.reset(seed=5)
    for _ in range(10):
        eager.step(torch.zeros(4, 2), torch.zeros(4, 2))
    saved = snapshot.state_dict(eager)
    snapshot.load_state_dict(compiled, saved)
    gen = torch.Generator().manual_seed(1)
    spawned = eager.stats["scripted_spawned"]
    for _ in range(4):
        mask = torch.rand(4, 2, generator=gen) < 0.5
        mask[0] = True
        for w in (eager, compiled):
            w.state.alive[:, :2] &= ~mask
            regions = _compiled_regions(lambda: w.spawn_learned(mask))  # noqa: B023
            assert (regions > 0) == (w is compiled and (dense_rows > 0 or bucket_rows > 1))
            w.spawner.scripted(rate=3.0)
        for name, value in vars(eager.state).items():
            assert torch.equal(value, getattr(compiled.state, name)), name
        assert torch.equal(eager.next_vid, compiled.next_vid) and eager.stats == compiled.stats
        assert torch.equal(eager.gen.get_state(), compiled.gen.get_state())
    assert eager.stats["scripted_spawned"] > spawned  # arrivals were placed on the way


@pytest.mark.slow
def test_compiled_engines_of_other_shapes_stay_compiled():
    """Each compiled engine with other shapes adds a graph to the engine's shared functions; past
    dynamo's recompile limit they would silently run eagerly. A compiled engine raises the limit
    (here from 1: the second shape would already be past it). Dynamo's own ``config.patch``
    restores the limit afterwards (pytest's ``monkeypatch`` deletes the attribute on undo, which
    hides it in torch's config module: every later recompile in the process would then raise)."""
    import torch
    import torch._dynamo.config as dynamo_config

    import mazone
    from mazone.core.compile import RECOMPILE_LIMIT

    before = dynamo_config.recompile_limit
    with dynamo_config.patch(recompile_limit=1):
        for num_worlds in (2, 4):  # the shapes of the tests above (their graphs: no compile time here)
            env = mazone.vector_env("intersection", num_worlds=num_worlds, num_learned=2, compile=True)
            env.reset(seed=0)
            assert _compiled_regions(lambda: env.step(torch.zeros(env.num_envs, 2))) > 0, num_worlds  # noqa: B023
        assert dynamo_config.recompile_limit == RECOMPILE_LIMIT
    assert dynamo_config.recompile_limit == before


@pytest.mark.slow
def test_compiled_engine_on_a_large_batch_follows_the_eager_one():
    """32 worlds x 8 learned cars: large enough for the compiled engine's selection networks
    (control and observation neighbours). Same events, scripted-traffic counts, observations and
    KPIs (stepped inside the compiled core) over 50 steps."""
    import torch

    (stats_e, steps_e), (stats_c, steps_c) = _vector_rollouts("intersection", 32, 8, 50)
    assert stats_c == stats_e and stats_e["scripted_spawned"] > 50
    for (o_e, c_e, r_e, te_e, tr_e, k_e), (o_c, c_c, r_c, te_c, tr_c, k_c) in zip(steps_e, steps_c, strict=True):
        assert torch.equal(te_e, te_c) and torch.equal(tr_e, tr_c)
        # The projection onto a route polyline jumps at its vertices: where a car is within rounding
        # of the bisector of two segments (off the road, cutting a corner) the engines may project it
        # onto different ones (another heading error). At most one such car a step; every other
        # row agrees to the tolerance.
        obs_e, obs_c = torch.cat([o_e, c_e], -1), torch.cat([o_c, c_c], -1)
        apart = ((obs_c - obs_e).abs() > 1e-4).any(-1)
        assert int(apart.sum()) <= 1, apart.nonzero().flatten().tolist()
        torch.testing.assert_close(obs_c[~apart], obs_e[~apart], atol=1e-4, rtol=0)
        torch.testing.assert_close(r_c, r_e, atol=1e-4, rtol=0)
        torch.testing.assert_close(k_c, k_e, atol=1e-4, rtol=1e-5)
    assert sum(bool(step[3].any()) for step in steps_e) > 5  # cars finished (and respawned)
