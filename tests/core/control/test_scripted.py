"""The scripted controller (:mod:`mazone.core.control.scripted`) drives like competent drivers: no
collisions, no gridlock, MOBIL lane changes, right of way, the crossing check.

The 1,000-simulated-minute figures are measured by ``examples/traffic_soak.py``-style runs; here a
smaller batch (tens of simulated minutes) keeps CI fast.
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


@pytest.mark.slow
@pytest.mark.parametrize("right_of_way", ["priority_road", "right_hand"])
def test_intersection_traffic_has_no_collisions_or_gridlock(right_of_way):
    cfg = make_config("intersection", num_learned=0, traffic_density=0.15, right_of_way=right_of_way)
    w, collisions = _run(cfg, worlds=48, steps=700)  # 56 simulated minutes
    st = w.stats
    assert collisions == 0
    assert st["scripted_exited"] > 500
    assert st["scripted_exited_60s"] / st["scripted_exited"] >= 0.95
    assert (w.state.speed[w.state.alive] > 0.5).float().mean() > 0.3  # traffic moves


@pytest.mark.slow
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


@pytest.mark.slow
@pytest.mark.parametrize("s_b", [111.0, 112.3])
def test_a_car_stopped_in_the_junction_waits_for_a_crossing_car(s_b):
    """A scripted car standing inside the junction (route 6) must not pull away into the side of a
    car crossing in front of it (route 10): the constant-velocity check of the centres with the
    bodies' half-widths misses the long car; the crossing check tests the boxes. The scene comes
    from a 1,024-minute right-hand soak (seed 1) where it was the only scripted collision."""
    from mazone.core.control import scripted

    def run():
        w = _two_cars([6, 10], [104.4, s_b], [0.0, 3.64], 10.0, right_of_way="right_hand")
        for _ in range(300):
            w.step(torch.zeros(1, 0), torch.zeros(1, 0))
        return w.stats["scripted_collisions"], w.stats["scripted_exited"]

    assert run() == (0, 2)  # no crash, both cars leave
    orig = scripted.emergency_brake
    try:  # without the crossing check (no conflict table) the same scene ends in a crash
        scripted.emergency_brake = lambda st, p, nb, ops, conflicts=None, yielding=None: orig(st, p, nb, ops)
        assert run()[0] > 0
    finally:
        scripted.emergency_brake = orig
