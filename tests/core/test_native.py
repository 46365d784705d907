"""The native pair kernels (``mazone.core.native``): the torch code's decisions and collisions bit
for bit, in the kernels' own calls and in whole rollouts (eager and compiled), clear errors for bad
inputs, and the torch fallback when the library cannot be built."""

import shutil
import subprocess
import sys

import pytest
import torch

import mazone
from mazone.core import native, traffic

HAS_CXX = shutil.which("g++") is not None


def _use_native(monkeypatch, on: bool) -> None:
    real = native.usable
    monkeypatch.setattr(native, "usable", real if on else (lambda x: False))


def _world(monkeypatch, scenario, num_worlds, on, steps, scripted, seed=3, **kw):
    with monkeypatch.context() as m:
        _use_native(m, on)
        env = mazone.vector_env(scenario, num_worlds=num_worlds, num_learned=4, final_observation=False, **kw)
    assert env.world.native == (on and native.available())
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


def _pair_inputs(env):
    w = env.world
    st, routes, p = w.state, w.routes, w.params
    nb = traffic.find_neighbors(st, w.scenario.control_neighbors, k_first=True)
    s_q = traffic.path_positions(st, routes, st.route, nb)
    d_front, _ = traffic.leader(nb.valid_f, s_q, st.s, nb.dim)
    return st, routes, p, nb, d_front


@pytest.mark.skipif(not HAS_CXX, reason="no C++ compiler")
@pytest.mark.parametrize("scenario", ["intersection", "roundabout", "highway"])
@pytest.mark.parametrize("scripted", [False, True])
def test_kernels_make_the_torch_decisions_on_engine_states(monkeypatch, scenario, scripted):
    """The path leader (distance and rank), right of way (yield flags and hold points) and the
    emergency brake (with and without the crossing test) on the states of a rollout, step by
    step: exactly the torch code's values (the compiled torch code's forms: the test of compiled
    engines below)."""
    env = _world(monkeypatch, scenario, 64, True, 0, scripted)
    conf = env.world.scenario.conflicts
    seen_yield = seen_brake = seen_cross = seen_lead = seen_changing = 0
    gen = torch.Generator().manual_seed(0)
    for step in range(100):
        st, routes, p, nb, d_front = _pair_inputs(env)
        prev = env.world.must_yield
        got = traffic.path_leader(st, routes, nb, native=True)
        want = traffic.path_leader(st, routes, nb)
        assert torch.equal(got[0], want[0]) and torch.equal(got[1], want[1]), step
        seen_lead += int((want[0] < traffic.INF).sum())
        seen_changing += int((st.prev_route != st.route).sum())
        if conf is not None:
            want = traffic.right_of_way(st, routes, conf, p, nb, d_front, prev)
            got = traffic.right_of_way(st, routes, conf, p, nb, d_front, prev, native=True)
            assert torch.equal(got[0], want[0]) and torch.equal(got[1], want[1]), step
            seen_yield += int(want[0].sum())
        for c in [None, conf] if conf is not None else [None]:
            want = traffic.emergency_brake(st, p, nb, c, prev)
            got = traffic.emergency_brake(st, p, nb, c, prev, native=True)
            assert torch.equal(got, want), step
            seen_brake += int(want.sum())
        if conf is not None:  # the dense torch form too (small batches, compiled engines)
            with monkeypatch.context() as m:
                m.setattr(traffic, "COMPACT_MIN_PAIRS", 10**9)
                first = {"idx": nb.idx[:, :1].contiguous(), "valid": nb.valid[:, :1].contiguous()}
                one = traffic.Neighbors(**first, k_first=True)
                sub = type(st)(**{k: v[:1] for k, v in vars(st).items()})
                dense = traffic.emergency_brake(sub, p, one, conf, prev[:1])
                assert torch.equal(traffic.emergency_brake(sub, p, one, conf, prev[:1], native=True), dense)
            plain = traffic.emergency_brake(st, p, nb, None, prev)
            seen_cross += int((want & ~plain).sum())
        if scripted:
            act = env.world.scripted_learned_actions().reshape(env.num_envs, 2)
        else:
            act = torch.rand(env.num_envs, 2, generator=gen) * 2 - 1
        env.step(act)
    assert seen_lead > 1000
    if scenario == "highway" and scripted:
        assert seen_changing > 10  # cars changing lanes (their positions from the lane they left)
    if conf is not None:
        assert seen_yield > 50
    if scenario != "roundabout":  # (its slow traffic rarely brakes hard)
        assert seen_brake > 10
    if scenario == "intersection":
        assert seen_cross > 0  # the crossing test decided some brakes


@pytest.mark.skipif(not HAS_CXX, reason="no C++ compiler")
def test_collision_kernel_finds_the_torch_hits():
    """Random scenes with many overlaps (both layouts of the pairs, one-sided pairs included) and
    the states of a crashing rollout: the kernel's hits are the torch code's."""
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
        got = neighbor_collisions(x, y, h, length, width, idx, valid, native=True)
        assert torch.equal(got, want), trial
        kf = (idx.permute(2, 0, 1).contiguous(), valid.permute(2, 0, 1).contiguous())
        assert torch.equal(neighbor_collisions(x, y, h, length, width, *kf, k_first=True, native=True), want)
        hits += int(want.sum())
    assert hits > 500


@pytest.mark.skipif(not HAS_CXX, reason="no C++ compiler")
def test_collision_kernel_on_a_crashing_rollout(monkeypatch):
    """Inside the steps of an eager engine whose learned cars drive at random (they crash): every
    collision test of the step, with the kernel and with the torch code, gives the same hits."""
    from mazone.core.collision import neighbor_collisions

    env = _world(monkeypatch, "intersection", 64, True, 0, False)
    calls, hits = [], []

    def both(*args, native=False, **kw):
        want = neighbor_collisions(*args, **kw)
        got = neighbor_collisions(*args, **kw, native=True)
        calls.append(torch.equal(got, want))
        hits.append(int(want.sum()))
        return want

    env.world._collisions = both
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


@pytest.mark.skipif(not HAS_CXX, reason="no C++ compiler")
@pytest.mark.parametrize("scenario", ["intersection", "merge", "highway"])
def test_native_rollouts_are_the_torch_rollouts(monkeypatch, scenario):
    """Eager engines with and without the kernels: the same states, observations, rewards and
    traffic counts over 120 steps (bit for bit), random and scripted actions."""
    for scripted in (False, True):
        a = _rollout_hash(_world(monkeypatch, scenario, 16, True, 0, scripted), 120, scripted)
        b = _rollout_hash(_world(monkeypatch, scenario, 16, False, 0, scripted), 120, scripted)
        assert a == b


@pytest.mark.skipif(not HAS_CXX, reason="no C++ compiler")
def test_compiled_engine_calls_the_kernels_and_matches_the_compiled_torch_engine(monkeypatch):
    """Inductor calls the kernels as external ops: the compiled engine with them steps exactly
    as the compiled engine without them."""
    a = _world(monkeypatch, "intersection", 16, True, 0, False, compile=True)
    b = _world(monkeypatch, "intersection", 16, False, 0, False, compile=True)
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        a.step(torch.zeros(a.num_envs, 2))
    names = {e.name for e in prof.events()}
    assert {f"mazone_native::{op}" for op in ("row_pairs", "brake_pairs", "collide_pairs", "path_leader")} <= names
    b.step(torch.zeros(b.num_envs, 2))
    assert _rollout_hash(a, 60, False) == _rollout_hash(b, 60, False)


@pytest.mark.skipif(not HAS_CXX, reason="no C++ compiler")
def test_bad_inputs_raise_naming_the_argument(monkeypatch):
    env = _world(monkeypatch, "intersection", 4, True, 5, False)
    st, routes, p, nb, d_front = _pair_inputs(env)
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


def test_without_the_library_the_engine_runs_the_torch_code(monkeypatch, tmp_path):
    """A failed build (here: a compiler that always fails) leaves the torch code in charge with the
    reason kept; ``MAZONE_NATIVE=0`` turns the kernels off."""
    fake = tmp_path / "cxx"
    fake.write_text("#!/bin/sh\necho 'no such compiler' >&2\nexit 3\n")
    fake.chmod(0o755)
    code = (
        "import mazone\nfrom mazone.core import native\n"
        "env = mazone.vector_env('intersection', num_worlds=2, num_learned=2)\nenv.reset(seed=0)\n"
        "import torch\nenv.step(torch.zeros(env.num_envs, 2))\n"
        "print(native.available(), env.world.native, '|', native.reason())\n"
    )
    for extra in ({"CXX": str(fake), "MAZONE_CACHE_DIR": str(tmp_path / "cache")}, {"MAZONE_NATIVE": "0"}):
        env = {**__import__("os").environ, **extra}
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
        assert out.returncode == 0, out.stderr[-2000:]
        line = out.stdout.strip().splitlines()[-1]
        assert line.startswith("False False |"), line
        assert ("failed (3)" in line and "no such compiler" in line) if "CXX" in extra else "MAZONE_NATIVE" in line
    assert not list((tmp_path / "cache").glob("native/*.so"))
