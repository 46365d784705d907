import numpy as np
import pytest
from highway_env.road.lane import LineType
from highway_env.road.road import RoadNetwork

from mazone.viz.frame import VehicleFrame, empty_vehicle_frame, road_drawing_from_network


def test_intersection_drawing_matches_network(intersection_network, intersection_drawing):
    d = intersection_drawing
    d.validate()
    lanes = [
        (f, t, i, lane)
        for f, tos in intersection_network.graph.items()
        for t, ls in tos.items()
        for i, lane in enumerate(ls)
    ]
    assert d.num_lanes == len(lanes) == 20
    for k, (f, t, i, lane) in enumerate(lanes):
        assert d.lane_ids[k] == (f, t, i)
        c, lb, rb = d.centers[k], d.left_boundaries[k], d.right_boundaries[k]
        np.testing.assert_allclose(c[0], lane.position(0.0, 0.0), atol=1e-9)
        np.testing.assert_allclose(c[-1], lane.position(lane.length, 0.0), atol=1e-9)
        # boundaries are exactly half a lane width either side of the center
        np.testing.assert_allclose(np.linalg.norm(lb - c, axis=1), lane.width_at(0) / 2, atol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(rb - c, axis=1), lane.width_at(0) / 2, atol=1e-9)
        np.testing.assert_allclose(lb[3], lane.position(3.0 * lane.length / (len(c) - 1), -2.0), atol=1e-9)
        # 1 m sampling
        assert np.linalg.norm(np.diff(c, axis=0), axis=1).max() <= 1.0 + 1e-9
    # the incoming lane o0 -> ir0 is [striped, continuous]
    k = d.lane_ids.index(("o0", "ir0", 0))
    assert (d.left_line_types[k], d.right_line_types[k]) == ("striped", "continuous")
    np.testing.assert_allclose(d.lane_widths, 4.0)
    # the access roads reach 100 m + outer distance from the centre
    assert d.bounds[0] == pytest.approx(-111.0) and d.bounds[3] == pytest.approx(111.0)


def test_highway_line_types_and_area():
    net = RoadNetwork.straight_road_network(lanes=3, length=50.0)
    area = np.array([[0.0, -2.0], [10.0, -2.0], [10.0, 30.0]])
    d = road_drawing_from_network(net, ds=2.0, intersection_area=area)
    assert d.left_line_types == ("continuous", "striped", "striped")
    assert d.right_line_types == ("none", "none", "continuous")
    assert d.centers[0].shape == (26, 2)
    assert d.bounds == pytest.approx((0.0, -2.0, 50.0, 30.0))
    assert LineType.CONTINUOUS_LINE == 3  # mapped to "continuous" above


def test_road_drawing_rejects_bad_arguments(intersection_network):
    with pytest.raises(ValueError, match="ds"):
        road_drawing_from_network(intersection_network, ds=0.0)
    with pytest.raises(ValueError, match="no lanes"):
        road_drawing_from_network(RoadNetwork())
    with pytest.raises(ValueError, match="intersection_area"):
        road_drawing_from_network(intersection_network, intersection_area=np.zeros((2, 2)))


def test_corners_rotate_with_heading():
    f = VehicleFrame(
        id=np.array([1, 2], dtype=np.int64),
        x=np.array([0.0, 10.0]),
        y=np.array([0.0, 5.0]),
        heading=np.array([0.0, np.pi / 2]),
        speed=np.zeros(2),
        length=np.array([4.0, 4.0]),
        width=np.array([2.0, 2.0]),
        learned=np.array([True, False]),
    )
    f.validate()
    c = f.corners()
    assert c.shape == (2, 4, 2)
    # heading 0: front at +x, "left" (lateral -w/2) at -y
    np.testing.assert_allclose(c[0], [[2, -1], [2, 1], [-2, 1], [-2, -1]], atol=1e-12)
    # heading +90 deg: front at +y, "left" at +x
    np.testing.assert_allclose(c[1], [[11, 7], [9, 7], [9, 3], [11, 3]], atol=1e-12)


def test_vehicle_frame_validate_names_bad_field(make_frame):
    f = make_frame()
    f.validate()
    bad = VehicleFrame(**{**f.__dict__, "speed": f.speed[:-1]})
    with pytest.raises(ValueError, match="speed"):
        bad.validate()
    bad = VehicleFrame(**{**f.__dict__, "id": f.id.astype(np.int32)})
    with pytest.raises(ValueError, match="id"):
        bad.validate()
    bad = VehicleFrame(**{**f.__dict__, "learned": f.learned.astype(np.int64)})
    with pytest.raises(ValueError, match="learned"):
        bad.validate()
    bad = VehicleFrame(**{**f.__dict__, "width": np.zeros_like(f.width)})
    with pytest.raises(ValueError, match="width"):
        bad.validate()
    empty_vehicle_frame().validate()
