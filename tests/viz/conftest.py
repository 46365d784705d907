import numpy as np
import pytest
from highway_env.envs import IntersectionEnv
from highway_env.road.road import RoadNetwork

from mazone.viz.frame import RoadDrawing, VehicleFrame, road_drawing_from_network


@pytest.fixture(scope="session")
def intersection_network() -> RoadNetwork:
    env = IntersectionEnv()
    env._make_road()
    return env.road.network


@pytest.fixture(scope="session")
def intersection_drawing(intersection_network) -> RoadDrawing:
    return road_drawing_from_network(intersection_network)


@pytest.fixture(scope="session")
def highway_drawing() -> RoadDrawing:
    return road_drawing_from_network(RoadNetwork.straight_road_network(lanes=3, length=300.0, speed_limit=30.0))


def _make_frame(n: int = 6, n_learned: int = 2, seed: int = 0, spread: float = 40.0) -> VehicleFrame:
    rng = np.random.default_rng(seed)
    ids = np.arange(10, 10 + n, dtype=np.int64)
    return VehicleFrame(
        id=ids,
        x=rng.uniform(-spread, spread, n),
        y=rng.uniform(-spread, spread, n),
        heading=rng.uniform(-np.pi, np.pi, n),
        speed=rng.uniform(0.0, 10.0, n),
        length=np.full(n, 5.0),
        width=np.full(n, 2.0),
        learned=np.arange(n) < n_learned,
        route={int(ids[i]): np.array([[0.0, 0.0], [5.0 * i, 20.0]]) for i in range(n_learned)},
    )


@pytest.fixture(scope="session")
def make_frame():
    """Factory of random frames: ``make_frame(n, n_learned, seed, spread)``."""
    return _make_frame
