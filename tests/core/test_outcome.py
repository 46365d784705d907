"""Outcome (:mod:`mazone.core.outcome`): each learned car's event, in priority order, and the
scripted cars that leave, on hand-made states."""

import torch

from mazone.core.outcome import (
    EVENT_ARRIVED,
    EVENT_COLLISION,
    EVENT_NAMES,
    EVENT_NONE,
    EVENT_OFF_ROAD,
    EVENT_TIMEOUT,
    learned_outcome,
    scripted_leaving,
)
from mazone.core.state import VehicleState


def _state(n: int, learned: int) -> VehicleState:
    st = VehicleState.empty(1, n, learned, torch.device("cpu"))
    st.alive[:] = True
    st.goal_s.fill_(100.0)
    return st


def test_event_codes_name_the_events():
    assert EVENT_NAMES[EVENT_NONE] == "none" and EVENT_NAMES[EVENT_COLLISION] == "collision"
    assert EVENT_NAMES[EVENT_OFF_ROAD] == "off_road" and EVENT_NAMES[EVENT_ARRIVED] == "arrived"
    assert EVENT_NAMES[EVENT_TIMEOUT] == "timeout"


def test_events_are_exclusive_in_priority_order():
    """Slot 0 collides while off road and past its goal (a collision); 1 is off road past its goal
    (off road); 2 arrives at its last step (arrived, not truncated); 3 times out; 4 drives on; 5 is
    empty."""
    st = _state(6, 6)
    hit = torch.zeros(1, 6, dtype=torch.bool)
    hit[0, 0] = True
    st.lateral[0, :2] = 5.0
    st.s[0, :3] = 120.0
    st.age[0, 2:4] = 10
    st.alive[0, 5] = False
    out = learned_outcome(st, 6, hit, off_road_lateral=4.0, max_steps=10)
    assert out.event[0].tolist() == [EVENT_COLLISION, EVENT_OFF_ROAD, EVENT_ARRIVED, EVENT_TIMEOUT, EVENT_NONE, 0]
    assert out.terminated[0].tolist() == [True, True, True, False, False, False]
    assert out.truncated[0].tolist() == [False, False, False, True, False, False]
    assert int((out.collided | out.off_road | out.arrived).sum()) == 3


def test_scripted_cars_leave_when_crashed_or_past_their_route_end():
    """Of four scripted cars one crashed into a learned car (not a scripted collision), one into
    another scripted car (both count), one is past its route's end, one drives on."""
    st = _state(6, 1)
    end = torch.tensor([50.0])
    routes = type("Routes", (), {"end_s": end})()
    st.route.zero_()
    st.s[0] = torch.tensor([0.0, 0.0, 10.0, 10.0, 60.0, 10.0])
    st.age[0, 4] = 500  # 50 s at dt 0.1: within QUICK_EXIT_S
    hit = torch.zeros(1, 6, dtype=torch.bool)
    hit[0, 2:4] = True
    leaving, counts = scripted_leaving(st, routes, hit, dt=0.1)
    assert leaving[0].tolist() == [False, False, True, True, True, False]
    assert counts.tolist() == [2, 1, 1]
    hit[0, 0] = True  # a learned car in the crash: the world's scripted collisions are not counted
    _, counts = scripted_leaving(st, routes, hit, dt=0.1)
    assert counts.tolist() == [0, 1, 1]
