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
