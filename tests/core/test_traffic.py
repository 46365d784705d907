"""Scripted traffic drives like competent drivers: no collisions, no gridlock, MOBIL lane changes.

The 1,000-simulated-minute figures are measured by ``scripts``-style runs reported in the issue
notes; here a smaller batch (tens of simulated minutes) keeps CI fast.
"""

import pytest
import torch

from mazone.core.world import World
from mazone.scenarios.config import make_config
from mazone.scenarios.registry import build_scenario


def _run(cfg, worlds, steps, seed=0):
    w = World(cfg, num_worlds=worlds, seed=seed, scenario=build_scenario(cfg))
    w.reset(seed=seed, warmup_s=0.0)
    collisions = 0
    for _ in range(steps):
        w.step(torch.zeros(worlds, 0), torch.zeros(worlds, 0))
        collisions += int(w.hit.sum())
        w.state.validate()
    return w, collisions


@pytest.mark.parametrize("right_of_way", ["priority_road", "right_hand"])
def test_intersection_traffic_has_no_collisions_or_gridlock(right_of_way):
    cfg = make_config("intersection", num_learned=0, traffic_density=0.15, right_of_way=right_of_way)
    w, collisions = _run(cfg, worlds=48, steps=700)  # 56 simulated minutes
    st = w.stats
    assert collisions == 0
    assert st["scripted_exited"] > 500
    assert st["scripted_exited_60s"] / st["scripted_exited"] >= 0.95
    assert (w.state.speed[w.state.alive] > 0.5).float().mean() > 0.3  # traffic moves


def test_highway_traffic_changes_lanes_without_collisions():
    cfg = make_config("highway", num_learned=0, traffic_density=0.6)
    w, collisions = _run(cfg, worlds=24, steps=600)
    assert collisions == 0
    assert w.stats["lane_changes"] > 20
    assert w.stats["scripted_exited"] > 100


def _two_cars(routes, s, speed, v0, **cfg):
    """A one-world intersection with exactly two scripted cars placed on ``routes`` at ``s``."""
    config = make_config("intersection", num_learned=0, num_scripted=2, traffic_density=0.0, **cfg)
    w = World(config, 1, seed=0, scenario=build_scenario(config))
    w.reset(seed=0, warmup_s=0.0)
    w.spawner.place_rows(
        torch.tensor([0, 0]),  # world 0, slots 0 and 1
        torch.tensor([0, 1]),
        torch.ones(2, dtype=torch.bool),
        torch.tensor(routes),
        torch.tensor(s),
        torch.tensor(speed),
        torch.full((2,), v0),
        torch.full((2,), 1.5),
        None,
    )
    w._refresh_control()
    return w


def test_yield_to_a_car_with_priority():
    """A car on the minor road holds at its stop line while a main-road car crosses."""
    # route 1: south straight (vertical, priority 1); route 4: west straight (horizontal, priority 3)
    w = _two_cars([1, 4], [85.0, 80.0], [8.0, 9.0], 1.0)
    min_gap, entered, yielded = 1e9, {}, False
    for t in range(300):
        w.step(torch.zeros(1, 0), torch.zeros(1, 0))
        st = w.state
        yielded |= bool(w.must_yield[0, 0])
        for k in range(2):
            if st.alive[0, k] and st.s[0, k] > 100.0:
                entered.setdefault(k, t)
        if st.alive.all():
            min_gap = min(min_gap, float(torch.hypot(st.x[0, 0] - st.x[0, 1], st.y[0, 0] - st.y[0, 1])))
    assert w.stats["scripted_exited"] == 2
    assert yielded and entered[1] < entered[0]  # the main-road car went first
    assert min_gap > 4.0


@pytest.mark.parametrize("scenario", ["intersection", "highway"])
def test_dense_learned_spawns_place_the_sparse_spawns_cars(scenario):
    """The compiled engine's respawn checks every learned slot (fixed shapes) and drops the rows
    outside the mask; with the same random numbers it must place exactly the eager engine's cars."""
    from mazone.core import snapshot

    cfg = make_config(scenario, num_learned=4)
    base = World(cfg, num_worlds=6, seed=2, scenario=build_scenario(cfg))
    base.reset(seed=2)
    for _ in range(20):
        base.step(torch.zeros(6, 4), torch.zeros(6, 4))
    saved = snapshot.state_dict(base)
    gen = torch.Generator().manual_seed(0)
    for _ in range(5):
        mask = torch.rand(6, 4, generator=gen) < 0.4
        mask[0, :] = True  # every slot of one world at once (disjoint cells)
        worlds = []
        # eager rows; every slot; then the respawning slots first in a fixed number of rows (the
        # compiled engine's above DENSE_SPAWN_ROWS, run eagerly here): all 24 slots, 20, exactly them
        for mode in (False, True, 24, 20, "exact"):
            w = World(cfg, num_worlds=6, seed=2, scenario=build_scenario(cfg))
            snapshot.load_state_dict(w, saved)
            w.state.alive[:, :4] &= ~mask
            if isinstance(mode, bool):
                w.spawner.learned(mask, dense=mode)
            else:
                rows = int(mask.sum()) if mode == "exact" else mode
                w.spawner._bucket_rows = lambda rows=rows: rows  # noqa: B023
                w.spawn_learned(mask)
            worlds.append(w)
        sparse = worlds[0]
        for other in worlds[1:]:
            for name, value in vars(sparse.state).items():
                assert torch.equal(value, getattr(other.state, name)), name
            assert torch.equal(sparse.next_vid, other.next_vid)
            assert sparse.stats == other.stats
            assert torch.equal(sparse.gen.get_state(), other.gen.get_state())
        assert bool(sparse.state.alive[:, :4][mask].all())


@pytest.mark.parametrize("s_b", [111.0, 112.3])
def test_a_car_stopped_in_the_junction_waits_for_a_crossing_car(s_b):
    """A scripted car standing inside the junction (route 6) must not pull away into the side of a
    car crossing in front of it (route 10): the constant-velocity check of the centres with the
    bodies' half-widths misses the long car; the crossing check tests the boxes. The scene comes
    from a 1,024-minute right-hand soak (seed 1) where it was the only scripted collision."""
    from mazone.core import traffic

    def run():
        w = _two_cars([6, 10], [104.4, s_b], [0.0, 3.64], 10.0, right_of_way="right_hand")
        for _ in range(300):
            w.step(torch.zeros(1, 0), torch.zeros(1, 0))
        return w.stats["scripted_collisions"], w.stats["scripted_exited"]

    assert run() == (0, 2)  # no crash, both cars leave
    orig = traffic.emergency_brake
    try:  # without the crossing check (no conflict table) the same scene ends in a crash
        traffic.emergency_brake = lambda st, p, nb, conflicts=None, yielding=None, compaction=None, native=False: orig(
            st, p, nb, native=native
        )
        assert run()[0] > 0
    finally:
        traffic.emergency_brake = orig


def test_a_scripted_arrival_enters_slow_enough_to_stop_behind_a_standing_car():
    """A standing car 70 m past a highway entry (beyond the 60 m within which an arrival takes the
    leader's speed): the arrival enters at most at sqrt(2 b (70 m - 15 m)), b the IDM's comfortable
    deceleration, not at the 30 m/s limit (the merge ramp's queue crashes before this bound)."""
    config = make_config("highway", num_learned=0, num_scripted=2, traffic_density=0.0)
    w = World(config, 1, seed=0, scenario=build_scenario(config))
    w.reset(seed=0, warmup_s=0.0)
    entries = w.scenario.entry_routes
    route = int(entries[1, 0])
    s0 = float(w.routes.spawn_s[route])
    w.spawner.place_rows(
        torch.tensor([0]),  # world 0, slot 0
        torch.tensor([0]),
        torch.ones(1, dtype=torch.bool),
        torch.tensor([route]),
        torch.tensor([s0 + 70.0]),
        torch.zeros(1),
        torch.full((1,), 1.0),
        torch.full((1,), 1.5),
        None,
    )
    arrive = torch.zeros(1, entries.shape[0], dtype=torch.bool)
    arrive[0, 1] = True
    u = torch.zeros(4, 1, entries.shape[0])  # the entry's first route, v0 = 1 (the speed limit)
    placed, mask = w.spawner._scripted_rows(torch.tensor([0]), arrive, u, dense=False)
    assert int(placed) == 1 and bool(mask[0, 1])
    b = -w.params.comfort_acc_min
    assert float(w.state.speed[0, 1]) == pytest.approx((2 * b * (70.0 - 15.0)) ** 0.5, rel=1e-5)
    # The same arrival with the standing car 200 m ahead enters at the speed limit.
    w.state.alive[0, 1] = False
    w.state.s[0, 0] = s0 + 200.0
    w.state.x[0, 0] += 130.0
    w.spawner._scripted_rows(torch.tensor([0]), arrive, u, dense=False)
    assert float(w.state.speed[0, 1]) == pytest.approx(30.0)


@pytest.mark.parametrize(("n", "k"), [(20, 10), (20, 8), (44, 10), (5, 5), (33, 1), (2, 1)])
def test_network_smallest_is_topk(n, k):
    """The compiled engine's neighbour selection (a sorting network on packed keys) gives topk's
    sorted values, with infinities and ties, and distinct exact indices."""
    from mazone.core.traffic import network_smallest

    gen = torch.Generator().manual_seed(n * 100 + k)
    d2 = torch.rand(6, 7, n, generator=gen) * 100
    d2[torch.rand(6, 7, n, generator=gen) < 0.3] = float("inf")
    d2[..., -1] = d2[..., 0]  # a tie in every row
    d2[0] = float("inf")  # rows of empty slots only
    val, idx = network_smallest(d2, k)
    ref, _ = torch.topk(d2, k, dim=-1, largest=False, sorted=True)
    assert torch.equal(val, ref)
    assert torch.equal(d2.gather(-1, idx), val)
    assert idx.dtype == torch.int64 and bool((idx.sort(-1).values.diff(dim=-1) > 0).all())


@pytest.mark.parametrize("n", [3, 8, 12, 13])
def test_selection_network_selects_every_zero_one_input(n):
    """Zero-one principle: a comparator network sorts (here: puts the k smallest first, in order)
    every input iff it does so for every 0 / 1 input."""
    from mazone.core.traffic import selection_network

    bits = torch.arange(2**n).unsqueeze(1).bitwise_right_shift(torch.arange(n)) & 1  # [2^n, n]
    for k in range(1, n + 1):
        cols = list(bits.unbind(1))
        for a, b, keep_min, keep_max in selection_network(n, k):
            lo, hi = cols[a], cols[b]
            cols[a], cols[b] = (torch.minimum(lo, hi) if keep_min else lo), (torch.maximum(lo, hi) if keep_max else hi)
        assert torch.equal(torch.stack(cols[:k], 1), bits.sort(1).values[:, :k]), k


def test_flagged_first_is_a_stable_sort_of_the_flags():
    """The spawn paths' order of the flagged entries first (a linear stable partition) equals the
    stable argsort of ``~flags`` it replaces, along either dimension, for empty and full masks."""
    import torch

    from mazone.core.spawn import flagged_first

    gen = torch.Generator().manual_seed(0)
    for shape, dim in (((8192,), -1), ((1024,), 0), ((371, 8), 1), ((5, 900), 0), ((37, 8), 1), ((0,), -1)):
        for p in (0.0, 0.3, 1.0):
            flags = torch.rand(*shape, generator=gen) < p
            want = torch.argsort((~flags).to(torch.int8), dim=dim, stable=True)
            assert torch.equal(flagged_first(flags, dim), want), (shape, dim, p)
