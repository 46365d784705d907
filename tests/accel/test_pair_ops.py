"""Every :class:`mazone.accel.PairOps` implementation makes the reference's decisions bit for bit:
in the operations' own calls on engine states and random scenes of all four scenarios, in whole
rollouts (eager and compiled); the native kernels' clear errors for bad inputs, and the torch
fallback when the library cannot be built."""

import shutil
import subprocess
import sys

import pytest
import torch

import mazone
from mazone.accel import PairOps, ReferencePairOps, native, select_pair_ops
from mazone.core import world as world_mod
from mazone.core.control.emergency import emergency_brake
from mazone.core.control.right_of_way import right_of_way
from mazone.core.neighbors import find_neighbors
from mazone.core.tensor_ops import INF

HAS_CXX = shutil.which("g++") is not None

REFERENCE = ReferencePairOps()


def _implementations() -> list[PairOps]:
    """The implementations other than the reference that run here."""
    return [native.NativePairOps()] if native.available() else []


def _world(monkeypatch, scenario, num_worlds, ops, steps, scripted, seed=3, **kw):
    with monkeypatch.context() as m:
        if ops is not None:
            m.setattr(world_mod, "select_pair_ops", lambda device: ops)
        env = mazone.vector_env(scenario, num_worlds=num_worlds, num_learned=4, final_observation=False, **kw)
    env.reset(seed=seed)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        if scripted:
            act = env.world.scripted_learned_actions().reshape(env.num_envs, 2)
        else:
            act = torch.rand(env.num_envs, 2, generator=gen) * 2 - 1
        env.step(act)
    return env


@pytest.mark.skipif(not HAS_CXX, reason="no C++ compiler")
def test_the_kernels_build_on_this_machine():
    assert native.available(), native.reason()
    assert native.reason() == ""
    assert list(native.cache_dir().glob("native/pairs_*.so"))
    assert not list(native.cache_dir().glob("native/.pairs_*"))  # no temporary file left
    assert isinstance(select_pair_ops(torch.device("cpu")), native.NativePairOps)


def _random_scene(st, gen):
    """The state ``st`` with random speeds, waiting times and heading errors (the same routes and
    positions along them): scenes the rollouts reach rarely."""
    out = type(st)(**{k: v.clone() for k, v in vars(st).items()})
    out.speed.copy_(torch.rand(st.speed.shape, generator=gen) * 15.0)
    out.wait.copy_(torch.rand(st.wait.shape, generator=gen) * 4.0)
    out.heading.add_(torch.randn(st.heading.shape, generator=gen) * 0.3)
    return out


def _compare(ops, st, routes, p, nb, conf, prev, follow):
    """Every operation of ``ops`` against the reference on one state; returns counts of what was
    decided (to check that the scenes exercise the rules)."""
    seen = {"lead": 0, "yield": 0, "brake": 0, "cross": 0, "hit": 0}
    got, want = ops.path_leader(st, routes, nb), REFERENCE.path_leader(st, routes, nb)
    assert torch.equal(got[0], want[0]) and torch.equal(got[1], want[1])
    d_front = want[0]
    seen["lead"] += int((d_front < INF).sum())
    if conf is not None:
        for f in (False, True) if follow else (False,):
            want = right_of_way(st, routes, conf, p, nb, d_front, prev, REFERENCE, follow=f)
            got = right_of_way(st, routes, conf, p, nb, d_front, prev, ops, follow=f)
            assert torch.equal(got[0], want[0]) and torch.equal(got[1], want[1])
            if f:
                assert all(torch.equal(a, b) for a, b in zip(got[2], want[2], strict=True))
            seen["yield"] += int(want[0].sum())
    plain = None
    for c in [None, conf] if conf is not None else [None]:
        want = emergency_brake(st, p, nb, REFERENCE, c, prev)
        got = emergency_brake(st, p, nb, ops, c, prev)
        assert torch.equal(got, want)
        seen["brake"] += int(want.sum())
        if c is None:
            plain = want
        else:
            seen["cross"] += int((want & ~plain).sum())
    valid = nb.valid & nb.row(st.alive) & nb.gather(st.alive)
    args = (st.x, st.y, st.heading, st.length, st.width, nb.idx, valid)
    want = REFERENCE.collisions(*args)
    assert torch.equal(ops.collisions(*args), want)
    seen["hit"] += int(want.sum())
    return seen


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["intersection", "roundabout", "highway", "merge"])
@pytest.mark.parametrize("scripted", [False, True])
def test_every_implementation_makes_the_reference_decisions(monkeypatch, scenario, scripted):
    """The path leader (distance and rank), right of way (yield flags, hold points and, where
    routes have no stop line, the leaders to follow), the emergency brake (with and without the
    crossing test) and the collision test on the states of a rollout of 64 worlds, and on random
    scenes made from them, step by step: exactly the reference's values."""
    impls = _implementations()
    if not impls:
        pytest.skip("no implementation besides the reference here")
    env = _world(monkeypatch, scenario, 64, None, 0, scripted)
    w = env.world
    conf, follow = w.scenario.conflicts, w.controller.follow_yields
    total = {"lead": 0, "yield": 0, "brake": 0, "cross": 0, "hit": 0, "changing": 0}
    gen = torch.Generator().manual_seed(0)
    for _ in range(100):
        st, routes, p = w.state, w.routes, w.params
        nb = find_neighbors(st, w.scenario.control_neighbors, k_first=True)
        for scene in (st, _random_scene(st, gen)):
            for ops in impls:
                for k, v in _compare(ops, scene, routes, p, nb, conf, w.must_yield, follow).items():
                    total[k] += v
        total["changing"] += int((st.prev_route != st.route).sum())
        if scripted:
            act = w.scripted_learned_actions().reshape(env.num_envs, 2)
        else:
            act = torch.rand(env.num_envs, 2, generator=gen) * 2 - 1
        env.step(act)
    assert total["lead"] > 1000
    if scenario == "highway" and scripted:
        assert total["changing"] > 10  # cars changing lanes (their positions from the lane they left)
    if conf is not None:
        assert total["yield"] > 50
    assert total["brake"] > 10
    if scenario == "intersection":
        assert total["cross"] > 0  # the crossing test decided some brakes


def test_collision_implementations_find_the_reference_hits():
    """Random scenes with many overlaps (one-sided pairs included): every implementation's hits
    are the reference's, which are the exact test's on the same pairs."""
    import numpy as np

    from mazone.core.collision import neighbor_collisions

    rng = np.random.default_rng(4)
    hits = 0
    for trial in range(20):
        w, v, k = 16, 12, 5
        x = torch.tensor(rng.uniform(0, 15, (w, v)), dtype=torch.float32)
        y = torch.tensor(rng.uniform(0, 15, (w, v)), dtype=torch.float32)
        h = torch.tensor(rng.uniform(-3.2, 3.2, (w, v)), dtype=torch.float32)
        length = torch.tensor(rng.uniform(3, 12, (w, v)), dtype=torch.float32)
        width = torch.tensor(rng.uniform(1.5, 2.6, (w, v)), dtype=torch.float32)
        idx = torch.tensor(rng.integers(0, v, (w, v, k)))
        valid = (idx != torch.arange(v).view(1, v, 1)) & torch.tensor(rng.random((w, v, k)) < 0.9)
        want = neighbor_collisions(x, y, h, length, width, idx, valid)
        kf = (idx.permute(2, 0, 1).contiguous(), valid.permute(2, 0, 1).contiguous())
        assert torch.equal(REFERENCE.collisions(x, y, h, length, width, *kf), want)
        for ops in _implementations():
            assert torch.equal(ops.collisions(x, y, h, length, width, *kf), want), trial
        hits += int(want.sum())
    assert hits > 500


@pytest.mark.slow
@pytest.mark.skipif(not HAS_CXX, reason="no C++ compiler")
def test_collision_kernel_on_a_crashing_rollout(monkeypatch):
    """Inside the steps of an eager engine whose learned cars drive at random (they crash): every
    collision test of the step, with the kernel and with the reference, gives the same hits."""
    env = _world(monkeypatch, "intersection", 64, None, 0, False)
    ops = env.world.pair_ops
    assert isinstance(ops, native.NativePairOps)
    calls, hits = [], []

    class Both(native.NativePairOps):
        def collisions(self, *args):
            want = REFERENCE.collisions(*args)
            calls.append(torch.equal(ops.collisions(*args), want))
            hits.append(int(want.sum()))
            return want

    env.world.pair_ops = Both()
    gen = torch.Generator().manual_seed(2)
    for _ in range(80):
        env.step(torch.rand(env.num_envs, 2, generator=gen) * 2 - 1)
    assert len(calls) == 80 and all(calls)
    assert sum(hits) > 20


def _rollout_hash(env, steps, scripted):
    import hashlib

    h = hashlib.sha256()
    gen = torch.Generator().manual_seed(5)
    for _ in range(steps):
        if scripted:
            act = env.world.scripted_learned_actions().reshape(env.num_envs, 2)
        else:
            act = torch.rand(env.num_envs, 2, generator=gen) * 2 - 1
        obs, rew, term, trunc, _ = env.step(act)
        st = env.world.state
        for t in (st.x, st.y, st.speed, st.heading, env.world.must_yield, obs, rew, term):
            h.update(t.numpy().tobytes())
    return h.hexdigest(), dict(env.world.stats)


@pytest.mark.slow
@pytest.mark.skipif(not HAS_CXX, reason="no C++ compiler")
@pytest.mark.parametrize("scenario", ["intersection", "merge", "highway"])
def test_native_rollouts_are_the_reference_rollouts(monkeypatch, scenario):
    """Eager engines with the kernels and with the reference: the same states, observations,
    rewards and traffic counts over 120 steps (bit for bit), random and scripted actions."""
    for scripted in (False, True):
        a = _rollout_hash(_world(monkeypatch, scenario, 16, None, 0, scripted), 120, scripted)
        b = _rollout_hash(_world(monkeypatch, scenario, 16, REFERENCE, 0, scripted), 120, scripted)
        assert a == b


@pytest.mark.slow
@pytest.mark.skipif(not HAS_CXX, reason="no C++ compiler")
def test_compiled_engine_calls_the_kernels_and_matches_the_compiled_reference_engine(monkeypatch):
    """Inductor calls the kernels as external ops: the compiled engine with them steps exactly
    as the compiled engine with the reference."""
    a = _world(monkeypatch, "intersection", 16, None, 0, False, compile=True)
    b = _world(monkeypatch, "intersection", 16, REFERENCE, 0, False, compile=True)
    assert isinstance(a.world.pair_ops, native.NativePairOps)
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        a.step(torch.zeros(a.num_envs, 2))
    names = {e.name for e in prof.events()}
    assert {f"mazone_native::{op}" for op in ("row_pairs", "brake_pairs", "collide_pairs", "path_leader")} <= names
    b.step(torch.zeros(b.num_envs, 2))
    assert _rollout_hash(a, 60, False) == _rollout_hash(b, 60, False)


@pytest.mark.skipif(not HAS_CXX, reason="no C++ compiler")
def test_bad_inputs_raise_naming_the_argument(monkeypatch):
    env = _world(monkeypatch, "intersection", 4, None, 5, False)
    st = env.world.state
    nb = find_neighbors(st, env.world.scenario.control_neighbors, k_first=True)
    k = nb.idx.shape[0]
    conf = env.world.scenario.conflicts
    flat = [t.reshape(-1) for t in (st.x, st.y, st.x, st.y, st.speed, st.speed, st.width, st.width)]
    flat += [t.reshape(-1) for t in (st.length, st.width, st.route, env.world.must_yield)]
    good = [nb.idx.reshape(k, -1), nb.valid.reshape(k, -1), *flat, conf.exists, st.x.shape[1], 1.0, 1.5, True]
    torch.ops.mazone_native.brake_pairs(*good)
    bad = list(good)
    bad[4] = bad[4].double()
    with pytest.raises(RuntimeError, match="cos has dtype Double"):
        torch.ops.mazone_native.brake_pairs(*bad)
    bad = list(good)
    bad[12] = torch.full_like(bad[12], 10**6)
    with pytest.raises(RuntimeError, match="route 1000000 out of range"):
        torch.ops.mazone_native.brake_pairs(*bad)
    bad = list(good)
    bad[15] = 7  # N is not a multiple of 7 slots
    with pytest.raises(RuntimeError, match="not a multiple"):
        torch.ops.mazone_native.brake_pairs(*bad)
    bad = list(good)
    bad[2] = bad[2][:-1]
    with pytest.raises(RuntimeError, match="x must be contiguous with"):
        torch.ops.mazone_native.brake_pairs(*bad)


@pytest.mark.slow
def test_without_the_library_the_engine_runs_the_reference(monkeypatch, tmp_path):
    """A failed build (here: a compiler that always fails) leaves the reference in charge with the
    reason kept; ``MAZONE_NATIVE=0`` turns the kernels off."""
    fake = tmp_path / "cxx"
    fake.write_text("#!/bin/sh\necho 'no such compiler' >&2\nexit 3\n")
    fake.chmod(0o755)
    code = (
        "import mazone\nfrom mazone.accel import native\n"
        "env = mazone.vector_env('intersection', num_worlds=2, num_learned=2)\nenv.reset(seed=0)\n"
        "import torch\nenv.step(torch.zeros(env.num_envs, 2))\n"
        "print(native.available(), type(env.world.pair_ops).__name__, '|', native.reason())\n"
    )
    for extra in ({"CXX": str(fake), "MAZONE_CACHE_DIR": str(tmp_path / "cache")}, {"MAZONE_NATIVE": "0"}):
        env = {**__import__("os").environ, **extra}
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
        assert out.returncode == 0, out.stderr[-2000:]
        line = out.stdout.strip().splitlines()[-1]
        assert line.startswith("False ReferencePairOps |"), line
        assert ("failed (3)" in line and "no such compiler" in line) if "CXX" in extra else "MAZONE_NATIVE" in line
    assert not list((tmp_path / "cache").glob("native/*.so"))
