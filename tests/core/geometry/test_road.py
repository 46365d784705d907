"""Route compilation and projection against highway-env's lane geometry."""

import numpy as np
import pytest
import torch

from mazone.scenarios import highway, intersection
from mazone.scenarios.config import make_config


@pytest.fixture(scope="module")
def sd():
    return intersection.build(make_config("intersection"))


def test_route_lengths_and_kinds(sd):
    r = sd.routes
    net = sd.network
    for k, spec in enumerate(r.specs):
        assert float(r.length[k]) == pytest.approx(sum(net.get_lane(k).length for k in spec.lanes), abs=1e-3)
    assert sorted(r.kind.tolist()) == [0] * 4 + [1] * 4 + [2] * 4  # straight, right, left per entry


def test_projection_matches_highway_env_local_coordinates(sd):
    r = sd.routes
    net = sd.network
    rng = np.random.default_rng(0)
    for route in range(r.num_routes):
        spec = r.specs[route]
        starts = np.cumsum([0] + [net.get_lane(k).length for k in spec.lanes])
        s_true = rng.uniform(1, float(r.length[route]) - 1, 64)
        lat_true = rng.uniform(-1.5, 1.5, 64)
        pos = []
        for s, lat in zip(s_true, lat_true, strict=True):
            j = int(np.searchsorted(starts, s, side="right") - 1)
            pos.append(net.get_lane(spec.lanes[j]).position(s - starts[j], lat))
        pos = torch.tensor(np.array(pos), dtype=torch.float32)
        rt = torch.full((64,), route)
        hint = torch.tensor(s_true, dtype=torch.float32) - 0.7
        s, lat, _ = r.project(rt, pos, hint, back=2, ahead=6)
        # arcs are sampled as chords: a few cm of slack on curves
        assert np.abs(s.numpy() - s_true).max() < 0.1
        assert np.abs(lat.numpy() - lat_true).max() < 0.05


def test_highway_routes_are_parallel_lanes():
    sd = highway.build(make_config("highway", lanes=4))
    r = sd.routes
    assert r.num_routes == 4
    assert torch.allclose(r.points[1, :, 1] - r.points[0, :, 1], torch.full((r.num_points,), 4.0))
    assert sd.lane_neighbors.tolist() == [[-1, 1], [0, 2], [1, 3], [2, -1]]


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["intersection", "roundabout"])
def test_projection_after_a_move_finds_the_nearest_point_of_the_wide_search(monkeypatch, scenario):
    """After a move the engine searches :data:`PROJECT_WINDOW` segments on each side of the
    estimated arc length. Cars driving at random (far off their lane on the curves, half of them
    reversing at the top reverse speed an action space allows) are projected at least as near as
    by the search before it, from 2 segments behind the last arc length to as far as a car can
    drive in a step (within 1 cm: towards the centre of a curve many points are about equally
    near); cars going forward get the same point."""
    import mazone
    from mazone.core.world import World

    seen = {"cars": 0, "same": 0, "reversing": 0, "far": 0}
    project = World._project

    def checked(self, advance=None):
        st, routes = self.state, self.routes
        if advance is None:
            return project(self, advance)
        pos = torch.stack([st.x, st.y], -1)
        s_wide, _, _ = routes.project(st.route, pos, st.s, back=2, ahead=self.proj_ahead)
        project(self, advance)
        a = st.alive
        route = st.route[a]
        here = routes.sample(route, st.s[a])[0]
        there = routes.sample(route, s_wide[a])[0]
        d, d_wide = (pos[a] - here).norm(dim=-1), (pos[a] - there).norm(dim=-1)
        assert bool((d <= d_wide + 0.01).all()), float((d - d_wide).max())
        fwd = st.speed[a] >= 0
        seen["cars"] += int(fwd.sum())
        seen["same"] += int((((st.s[a] - s_wide[a]).abs() < 1e-4) & fwd).sum())
        seen["reversing"] += int((st.speed[a] < -0.5).sum())
        seen["far"] += int((st.lateral[a].abs() > 2.0).sum())

    monkeypatch.setattr(World, "_project", checked)
    env = mazone.vector_env(scenario, num_worlds=16, num_learned=4, final_observation=False, max_reverse_speed=5.0)
    env.reset(seed=1)
    gen = torch.Generator().manual_seed(0)
    for _ in range(150):
        act = torch.rand(env.num_envs, 2, generator=gen) * 2 - 1
        act[::2, 0] = -1.0  # half the cars brake, then reverse
        env.step(act)
    assert seen["cars"] > 10_000 and seen["reversing"] > 100 and seen["far"] > 100, seen
    assert seen["same"] == seen["cars"], seen
