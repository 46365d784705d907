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


def test_compiled_engine_with_realized_pair_inputs_matches_eager(monkeypatch):
    """With every per-car tensor of the pair code realized (``REALIZE_MIN_NUMEL`` 0: what large
    batches do), the compiled engine's graphs store them into buffers (inductor's
    ``force_stride_order`` prim) and it still follows the eager one over an episode. (The torch
    pair code: the native kernels take the per-car tensors as they are.)"""
    from mazone.core import native, world
    from mazone.core.geometry import road

    monkeypatch.setattr(native, "usable", lambda x: False)
    monkeypatch.setattr(road, "REALIZE_MIN_NUMEL", 0)
    traced: list[int] = []
    inductor = world._inductor_backend

    def counting(gm, example_inputs):
        traced.append(sum("inductor_force_stride_order" in str(n.target) for n in gm.graph.nodes))
        return inductor(gm, example_inputs)

    monkeypatch.setattr(world, "_inductor_backend", counting)
    compiled = intersection_v0.parallel_env(num_learned=3, compile=True)
    eager = intersection_v0.parallel_env(num_learned=3)
    # The seed of the test above: with others the rounding differences grow to about 2e-4 by the
    # 40th step (seed 3, realized or not: the controllers amplify them), past its tolerance.
    got, want = _trace(compiled, 7, 60), _trace(eager, 7, 60)
    assert len(got) == len(want) > 20
    for (o_c, r_c, e_c), (o_e, r_e, e_e) in zip(got, want, strict=True):
        assert o_c.keys() == o_e.keys() and e_c == e_e
        for agent in o_e:
            np.testing.assert_allclose(o_c[agent], o_e[agent], atol=1e-4)
        for agent in r_e:
            assert r_c[agent] == pytest.approx(r_e[agent], abs=1e-4)
    assert max(traced) >= 10, traced


def test_compiled_env_passes_the_parallel_api_test():
    parallel_api_test(intersection_v0.parallel_env(num_learned=2, compile=True), num_cycles=60)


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


@pytest.mark.parametrize("scenario", ["intersection", "highway", "merge"])
def test_compiled_engine_compiles_once_on_large_batches(scenario):
    """Batches big enough for the eager engine's compact pair lists (nonzero: data-dependent sizes)
    and its cached constants must not break the compiled graphs or recompile them step by step."""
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


def test_compiled_engines_of_other_shapes_stay_compiled():
    """Each compiled engine with other shapes adds a graph to the engine's shared functions; past
    dynamo's recompile limit they would silently run eagerly. A compiled engine raises the limit
    (here from 1: the second shape would already be past it). Dynamo's own ``config.patch``
    restores the limit afterwards (pytest's ``monkeypatch`` deletes the attribute on undo, which
    hides it in torch's config module: every later recompile in the process would then raise)."""
    import torch
    import torch._dynamo.config as dynamo_config

    import mazone
    from mazone.core.world import RECOMPILE_LIMIT

    before = dynamo_config.recompile_limit
    with dynamo_config.patch(recompile_limit=1):
        for num_worlds in (2, 4):  # the shapes of the tests above (their graphs: no compile time here)
            env = mazone.vector_env("intersection", num_worlds=num_worlds, num_learned=2, compile=True)
            env.reset(seed=0)
            assert _compiled_regions(lambda: env.step(torch.zeros(env.num_envs, 2))) > 0, num_worlds  # noqa: B023
        assert dynamo_config.recompile_limit == RECOMPILE_LIMIT
    assert dynamo_config.recompile_limit == before


def test_realize_computes_a_buffer_only_under_compile():
    """``realize`` is the identity eagerly; in a traced graph large tensors go through inductor's
    ``force_stride_order`` prim (inductor would otherwise recompute their producer at every pair
    that reads them), small ones stay inlined; the values are the same. Compiled with inductor,
    the realized tensor is a buffer of its own, the inlined one is not."""
    import torch

    from mazone.core.geometry.road import REALIZE_MIN_NUMEL, realize

    x = torch.randn(4, REALIZE_MIN_NUMEL // 4)
    assert realize(x) is x
    seen = []

    def backend(gm, example_inputs):
        seen.append({str(n.target) for n in gm.graph.nodes if n.op == "call_function"})
        return gm.forward

    f = torch.compile(lambda a: realize(torch.cos(a)) * 2, backend=backend, dynamic=False)
    for t, traced in ((x, True), (x[:, :3], False)):  # the second shape is a second graph
        seen.clear()
        torch.testing.assert_close(f(t), torch.cos(t) * 2, rtol=0, atol=0)
        assert any("inductor_force_stride_order" in op for op in seen[0]) == traced, seen
    from torch._inductor.utils import run_and_get_code

    from mazone.core.world import compile_fn

    index = torch.randint(0, x.numel(), (x.numel(), 8), generator=torch.Generator().manual_seed(0))

    def pairs(realized):
        def f(a, i):
            c = torch.cos(a)
            return (realize(c) if realized else c).reshape(-1)[i]

        out, code = run_and_get_code(compile_fn(f), x, index)
        torch.testing.assert_close(out, torch.cos(x).reshape(-1)[index])
        return f"empty_strided_cpu({tuple(x.shape)}" in "".join(code)

    assert pairs(True) and not pairs(False)


def test_compiled_engine_on_a_large_batch_follows_the_eager_one():
    """32 worlds x 8 learned cars: large enough for the compiled engine's selection networks
    (control and observation neighbours) and the eager engine's compact pair lists. Same events,
    scripted-traffic counts, observations and KPIs (stepped inside the compiled core) over 50
    steps."""
    import torch

    (stats_e, steps_e), (stats_c, steps_c) = _vector_rollouts("intersection", 32, 8, 50)
    assert stats_c == stats_e and stats_e["scripted_spawned"] > 50
    for (o_e, c_e, r_e, te_e, tr_e, k_e), (o_c, c_c, r_c, te_c, tr_c, k_c) in zip(steps_e, steps_c, strict=True):
        assert torch.equal(te_e, te_c) and torch.equal(tr_e, tr_c)
        torch.testing.assert_close(torch.cat([o_c, c_c], -1), torch.cat([o_e, c_e], -1), atol=1e-4, rtol=0)
        torch.testing.assert_close(r_c, r_e, atol=1e-4, rtol=0)
        torch.testing.assert_close(k_c, k_e, atol=1e-4, rtol=1e-5)
    assert sum(bool(step[3].any()) for step in steps_e) > 5  # cars finished (and respawned)


@pytest.mark.parametrize(("fraction", "swap"), [(1.0, False), (0.0, False), (1.0, True)])
def test_compiled_crossing_list_makes_the_dense_decisions(monkeypatch, fraction, swap):
    """A compiled engine on enough pairs runs the emergency brake's crossing test on a fixed-size
    list of the candidate pairs. The scene of the crossing check's own test (a car standing in the
    junction, a long car crossing in front: without the check it pulls away into its side) with
    the lists from one pair on: a list as long as the pairs (``fraction`` 1) takes the decisions
    of the test on every pair; with no rows (0) the steps with a candidate overflow and are
    computed again on every pair. Both leave exactly the dense engine's states, step by step, and
    both cars leave without a crash. ``swap``: the two cars in the other slots, so that the pair
    that needs the check is the last one, where the list's unused rows point (they must not
    overwrite its decision)."""
    import torch

    from mazone.core import native, traffic
    from mazone.core.world import World
    from mazone.scenarios.config import make_config
    from mazone.scenarios.registry import build_scenario

    monkeypatch.setattr(native, "usable", lambda x: False)  # the torch code's lists (the kernel has none)
    monkeypatch.setattr(traffic, "CROSSING_ROWS", fraction)
    cfg = make_config(
        "intersection", num_learned=0, num_scripted=2, traffic_density=0.0, right_of_way="right_hand", compile=True
    )

    def run(fn, dense):
        with monkeypatch.context() as m:  # the lists from 1 pair on, or never
            m.setattr(traffic, "COMPACT_MIN_PAIRS", 10**9 if dense else 1)
            return fn()

    def scene(dense):  # tests/core/test_traffic.py::test_a_car_stopped_in_the_junction_waits_for_a_crossing_car
        w = run(lambda: World(cfg, 1, seed=0, scenario=build_scenario(cfg)), dense)
        run(lambda: w.reset(seed=0, warmup_s=0.0), dense)
        args = ([[6, 10]], [[104.4, 111.0]], [[0.0, 3.64]], [[10.0, 10.0]], [[1.5, 1.5]])
        args = tuple([a[0][::-1]] if swap else a for a in args)
        rows = (torch.tensor([0, 0]), torch.tensor([0, 1]), torch.ones(2, dtype=torch.bool))  # world 0, slots 0, 1
        w.spawner.place_rows(*rows, *(torch.tensor(a[0]) for a in args), None)
        run(w._refresh_control, dense)
        return w

    listed, dense = scene(False), scene(True)
    redone = []
    redo = listed._redo_dense_control
    monkeypatch.setattr(listed, "_redo_dense_control", lambda o: redone.append(o is not None and bool(o)) or redo(o))
    for _ in range(300):
        run(lambda: listed.step(torch.zeros(1, 0), torch.zeros(1, 0)), dense=False)
        run(lambda: dense.step(torch.zeros(1, 0), torch.zeros(1, 0)), dense=True)
        for name, value in vars(dense.state).items():
            assert torch.equal(value, getattr(listed.state, name)), name
        assert torch.equal(dense.ctl.accel, listed.ctl.accel)
    assert dense.stats == listed.stats
    assert (listed.stats["scripted_collisions"], listed.stats["scripted_exited"]) == (0, 2)
    assert len(redone) == 300 and any(redone) == (fraction == 0.0)


def test_compiled_collision_list_finds_the_dense_hits(monkeypatch):
    """A compiled engine on enough pairs runs the exact collision test on a fixed-size list of the
    pairs whose bounding circles overlap. Learned cars driving at random crash into each other and
    into scripted cars: a list as long as the pairs gives exactly the dense engine's states,
    events and rewards, step by step; with no rows, every step with a candidate overflows, is
    computed again from its collisions on (:meth:`World._redo_outcome`), and gives them too."""
    import torch

    import mazone
    from mazone.core import collision, native, traffic
    from mazone.core.outcome import EVENT_COLLISION

    monkeypatch.setattr(native, "usable", lambda x: False)  # the torch code's lists (the kernel has none)

    def run(fn, dense, fraction=1.0):
        with monkeypatch.context() as m:  # the lists from 1 pair on, or never
            m.setattr(traffic, "COMPACT_MIN_PAIRS", 10**9 if dense else 1)
            m.setattr(collision, "COLLISION_ROWS", fraction)
            return fn()

    def make(dense, fraction=1.0):
        env = run(lambda: mazone.vector_env("intersection", num_worlds=4, num_learned=8, compile=True), dense, fraction)
        run(lambda: env.reset(seed=5), dense, fraction)
        redone = []
        redo = env.world._redo_outcome
        env.world._redo_outcome = lambda *a: redone.append(True) or redo(*a)
        return env, redone

    ref, _ = make(dense=True)
    runs = {f: make(dense=False, fraction=f) for f in (1.0, 0.0)}
    gen = torch.Generator().manual_seed(1)
    crashes = 0
    for _ in range(250):
        act = torch.rand(ref.num_envs, 2, generator=gen) * 2 - 1
        want = run(lambda act=act: ref.step(act), dense=True)
        crashes += int((want[4]["event"] == EVENT_COLLISION).sum())
        for f, (env, _) in runs.items():
            got = run(lambda env=env, act=act: env.step(act), dense=False, fraction=f)
            for name, value in vars(ref.world.state).items():
                assert torch.equal(value, getattr(env.world.state, name)), (f, name)
            assert torch.equal(ref.world.hit, env.world.hit), f
            for a, b in zip(want[:4], got[:4], strict=True):
                assert torch.equal(a, b), f
            assert torch.equal(want[4]["event"], got[4]["event"]), f
    assert crashes > 10, crashes
    assert all(env.world.stats == ref.world.stats for env, _ in runs.values())
    assert not runs[1.0][1] and len(runs[0.0][1]) > 5, (len(runs[1.0][1]), len(runs[0.0][1]))
