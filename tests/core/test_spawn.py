"""Spawns (:mod:`mazone.core.spawn`): the placements every path makes are the eager engine's, a
scripted arrival enters slow enough to stop, the spawn order helper is a stable sort."""

import pytest
import torch

from mazone.core.world import World
from mazone.scenarios.config import make_config
from mazone.scenarios.registry import build_scenario


def _world(scenario, num_worlds=1, seed=0, **config):
    cfg = make_config(scenario, **config)
    return World(cfg, num_worlds, seed=seed, scenario=build_scenario(cfg))


@pytest.mark.slow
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


def test_flagged_first_is_a_stable_sort_of_the_flags():
    """The spawn paths' order of the flagged entries first (a linear stable partition) equals the
    stable argsort of ``~flags`` it replaces, along either dimension, for empty and full masks."""
    from mazone.core.spawn import flagged_first

    gen = torch.Generator().manual_seed(0)
    for shape, dim in (((8192,), -1), ((1024,), 0), ((371, 8), 1), ((5, 900), 0), ((37, 8), 1), ((0,), -1)):
        for p in (0.0, 0.3, 1.0):
            flags = torch.rand(*shape, generator=gen) < p
            want = torch.argsort((~flags).to(torch.int8), dim=dim, stable=True)
            assert torch.equal(flagged_first(flags, dim), want), (shape, dim, p)


def test_reset_places_every_learned_car_clear_of_the_others():
    """After a reset every learned slot holds a car, with a fresh id, no two cars nearer than the
    spawn clearance (:data:`mazone.core.spawn.LEARNED_CLEAR_RADIUS`) unless the spawn counted a conflict."""
    from mazone.core.spawn import LEARNED_CLEAR_RADIUS

    w = _world("intersection", num_worlds=4, seed=3, num_learned=4)
    w.reset(seed=3)
    st = w.state
    assert bool(st.alive[:, :4].all())
    vid = st.vid[:, :4]
    assert all(len(set(row.tolist())) == 4 for row in vid)
    if w.stats["spawn_conflicts"] == 0:
        d = torch.cdist(torch.stack([st.x[:, :4], st.y[:, :4]], -1), torch.stack([st.x, st.y], -1))
        d[~st.alive.unsqueeze(1).expand_as(d)] = float("inf")
        d[:, torch.arange(4), torch.arange(4)] = float("inf")
        assert float(d.min()) >= LEARNED_CLEAR_RADIUS


def test_no_arrivals_without_traffic_density():
    w = _world("highway", num_learned=1, traffic_density=0.0)
    w.reset(seed=0)
    for _ in range(20):
        w.step(torch.zeros(1, 1), torch.zeros(1, 1))
    assert w.stats["scripted_spawned"] == 0
    assert not bool(w.state.alive[:, 1:].any())
