"""The roundabout layout: routes, ring right of way, entry gap acceptance."""

import torch

import mazone
from mazone.scenarios.roundabout import TURN_KINDS


def test_roundabout_routes_and_right_of_way():
    venv = mazone.vector_env("roundabout", num_worlds=4, num_learned=2)
    routes = venv.world.routes
    # Four exits per entry: right, straight, left, U-turn (route kinds 1, 0, 2, 3).
    assert routes.kind.view(4, 4).tolist() == [[1, 0, 2, 3]] * 4
    assert TURN_KINDS == ("right", "straight", "left", "u_turn")
    # Continuous polylines: no jump between samples larger than the sampling step (+ slack).
    n = (routes.length / routes.ds).long()
    for r in range(routes.num_routes):
        seg = torch.hypot(routes.seg_x[r, : n[r]], routes.seg_y[r, : n[r]])
        assert float(seg.max()) < 1.5 * routes.ds
    (ring,) = venv.world.scenario.rules
    # Route 0 (south entry, first exit) is passed at its merge point by the routes that circulate
    # through the south entry: from the east (U-turn), north (left, U-turn), west (straight, left, U-turn).
    assert torch.isfinite(ring.pass_s[0]).nonzero().flatten().tolist() == [7, 10, 11, 13, 14, 15]
    venv.reset(seed=0)
    events = torch.zeros(5, dtype=torch.long)
    for _ in range(400):
        _, _, _, _, info = venv.step(venv.scripted_actions())
        events += torch.bincount(info["event"], minlength=5)
    assert events[3] >= 4  # arrivals
    assert events[1] == 0 and venv.world.stats["scripted_collisions"] == 0


def test_roundabout_entry_yields_to_a_circulating_car():
    venv = mazone.vector_env("roundabout", num_worlds=1, num_learned=1, num_scripted=2, traffic_density=0.0)
    venv.reset(seed=0)
    w = venv.world
    (ring,) = w.scenario.rules
    st = w.state
    st.alive[:] = False

    def put(slot, route, s, speed):
        pos, head = w.routes.sample(torch.tensor([[route]]), torch.tensor([[s]]))
        st.x[0, slot], st.y[0, slot], st.heading[0, slot] = pos[0, 0, 0], pos[0, 0, 1], head[0, 0]
        st.route[0, slot], st.prev_route[0, slot], st.s[0, slot] = route, route, s
        st.speed[0, slot], st.alive[0, slot] = speed, True

    stop = float(w.routes.stop_s[0])
    put(0, 0, stop - 8.0, 4.0)  # approaching the south entry
    assert not bool(ring.must_yield(st, w.routes, w.params)[0, 0])
    put(1, 13, float(ring.pass_s[0, 13]) - 15.0, 8.0)  # 15 m upstream of its merge point on the ring
    assert bool(ring.must_yield(st, w.routes, w.params)[0, 0])
    st.s[0, 1] = float(ring.pass_s[0, 13]) + 12.0  # already past it
    assert not bool(ring.must_yield(st, w.routes, w.params)[0, 0])
    # A slow car that has just entered the ring upstream (3 m/s, 30 m before the merge point) is
    # judged at its desired speed, not its current one: it accelerates (judged at 3 m/s it looked
    # 13 s away, the entering car committed, and they collided).
    st.s[0, 0], st.speed[0, 0] = stop - 30.0, 9.8
    put(1, 13, float(ring.pass_s[0, 13]) - 30.0, 3.0)
    st.v0[0, 1] = 1.0  # it wants the ring's speed
    assert bool(ring.must_yield(st, w.routes, w.params)[0, 0])
    st.speed[0, 1] = 0.0
    st.s[0, 1] = float(ring.pass_s[0, 13]) - 120.0  # far upstream: no conflict
    assert not bool(ring.must_yield(st, w.routes, w.params)[0, 0])
