import time

import numpy as np
import pytest

from mazone.viz.frame import VehicleFrame, empty_vehicle_frame
from mazone.viz.render import (
    GRASS_RGB,
    LEARNED_RGB,
    MARKING_RGB,
    ROAD_RGB,
    SCRIPTED_RGB,
    follow_center,
    render_top_down,
)


def one_car(x, y, heading, learned=True, length=10.0, width=4.0):
    return VehicleFrame(
        id=np.array([7], dtype=np.int64),
        x=np.array([x]),
        y=np.array([y]),
        heading=np.array([heading]),
        speed=np.zeros(1),
        length=np.array([length]),
        width=np.array([width]),
        learned=np.array([learned]),
    )


def mask_of(img, rgb):
    return np.all(img == np.asarray(rgb, dtype=np.uint8), axis=-1)


def test_shape_dtype_and_road(intersection_drawing):
    img = render_top_down(intersection_drawing, empty_vehicle_frame(), width=320, height=200)
    assert img.shape == (200, 320, 3) and img.dtype == np.uint8
    # the whole road fits: centre pixel is on the junction, corners are off-road
    assert mask_of(img[95:105, 155:165], ROAD_RGB).mean() > 0.5
    assert tuple(img[2, 2]) == GRASS_RGB
    assert mask_of(img, MARKING_RGB).sum() > 100
    assert img.max() > 0


def test_car_position_and_rotation(intersection_drawing):
    ppm = 5.0
    # a 10 m x 4 m learned car, 20 m east and 10 m "down" of the centre, heading along +x
    img = render_top_down(intersection_drawing, one_car(20.0, 10.0, 0.0), center=(0.0, 0.0), pixels_per_meter=ppm)
    car = mask_of(img, LEARNED_RGB)
    rows, cols = np.nonzero(car)
    # body fill minus the dark windshield band at the front (+x)
    assert cols.min() == pytest.approx(300 + 15 * ppm, abs=2)
    assert cols.max() == pytest.approx(300 + (25 - 2.5) * ppm, abs=2)
    assert rows.min() == pytest.approx(300 + 8 * ppm, abs=2)
    assert rows.max() == pytest.approx(300 + 12 * ppm, abs=2)
    # rotated by +90 deg: long side now along the rows, front (band) at larger rows
    img = render_top_down(
        intersection_drawing,
        one_car(20.0, 10.0, np.pi / 2),
        center=(0.0, 0.0),
        pixels_per_meter=ppm,
    )
    rows, cols = np.nonzero(mask_of(img, LEARNED_RGB))
    assert cols.max() - cols.min() == pytest.approx(4 * ppm, abs=2)
    assert rows.min() == pytest.approx(300 + 5 * ppm, abs=2)
    assert rows.max() == pytest.approx(300 + (15 - 2.5) * ppm, abs=2)
    band = np.nonzero(np.all(img == (np.asarray(LEARNED_RGB) * 0.55).astype(np.uint8), axis=-1))
    assert band[0].min() > rows.max() - 2


def test_learned_and_scripted_colours(intersection_drawing, make_frame):
    frame = make_frame(n=6, n_learned=2, spread=30.0)
    img = render_top_down(intersection_drawing, frame, center=(0.0, 0.0), pixels_per_meter=4.0)
    assert mask_of(img, LEARNED_RGB).sum() > 0
    assert mask_of(img, SCRIPTED_RGB).sum() > 0
    scripted_only = VehicleFrame(**{**frame.__dict__, "learned": np.zeros(6, bool), "route": {}})
    img2 = render_top_down(intersection_drawing, scripted_only, center=(0.0, 0.0), pixels_per_meter=4.0)
    assert mask_of(img2, LEARNED_RGB).sum() == 0


def test_camera_follows_on_long_highway(highway_drawing):
    frame = one_car(150.0, 4.0, 0.0, learned=False, length=5.0, width=2.0)
    img = render_top_down(highway_drawing, frame, width=200, height=100, center=(150.0, 4.0), pixels_per_meter=8.0)
    rows, cols = np.nonzero(mask_of(img, SCRIPTED_RGB))
    assert abs(cols.mean() - 100 + 2.5 * 8 * 0.25 / 2) < 3 and abs(rows.mean() - 50) < 2
    # dashes start every 7.33 m of arc length from the lane start (x = 0), wherever the camera is
    for cx in (100.0, 103.0):
        img = render_top_down(highway_drawing, frame, width=200, height=100, center=(cx, 4.0), pixels_per_meter=8.0)
        row = mask_of(img, MARKING_RGB)[50 - 16]  # the striped line between lanes 0 and 1, y = 2
        starts = np.flatnonzero(np.diff(row.astype(int)) == 1) + 1
        starts = starts[(starts > 2) & (starts < 198)]
        assert len(starts) >= 3
        x_world = (starts - 100) / 8.0 + cx
        phase = np.mod(x_world + 1.0, 7.33) - 1.0
        np.testing.assert_allclose(phase, 0.0, atol=0.2)


def test_rejects_bad_view(intersection_drawing):
    f = empty_vehicle_frame()
    with pytest.raises(ValueError, match="width and height"):
        render_top_down(intersection_drawing, f, width=0)
    with pytest.raises(ValueError, match="pixels_per_meter"):
        render_top_down(intersection_drawing, f, pixels_per_meter=-1.0)
    with pytest.raises(ValueError, match="center"):
        render_top_down(intersection_drawing, f, center=(0.0, np.nan))


def test_render_speed_report(intersection_drawing, make_frame, capsys):
    frame = make_frame(n=20, n_learned=4)
    render_top_down(intersection_drawing, frame)
    t = time.perf_counter()
    for _ in range(20):
        img = render_top_down(intersection_drawing, frame)
    ms = (time.perf_counter() - t) / 20 * 1e3
    with capsys.disabled():
        print(f"\nrender_top_down 600x600, 20 cars: {ms:.2f} ms/frame")
    assert img.shape == (600, 600, 3)


def test_follow_center(make_frame):
    frame = make_frame(n=6, n_learned=2)
    assert follow_center(frame) == pytest.approx((frame.x[:2].mean(), frame.y[:2].mean()))
    scripted = VehicleFrame(**{**frame.__dict__, "learned": np.zeros(6, bool)})
    assert follow_center(scripted) == pytest.approx((frame.x.mean(), frame.y.mean()))
    assert follow_center(empty_vehicle_frame()) == (0.0, 0.0)
