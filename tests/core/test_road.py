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
