import numpy as np
import pytest
import torch

from mazone.explain.attribution import (
    aggregate_slots,
    neighbor_slots,
    object_attributions,
    resolve_baseline,
    slot_families,
)

LAYOUT = {"ego": slice(0, 2), "neighbor_0": slice(2, 4), "neighbor_1": slice(4, 6), "route": slice(6, 7)}
NAMES = ("ego_speed", "ego_lat", "neighbor_0_dx", "neighbor_0_dy", "neighbor_1_dx", "neighbor_1_dy", "route_dist")


class _Env:
    def baseline_observation(self, name):
        assert name == "empty_road"
        return torch.full((7,), 0.5)


def test_baselines():
    assert torch.equal(resolve_baseline("zeros", 7), torch.zeros(7))
    assert torch.equal(resolve_baseline("empty_road", 7, _Env()), torch.full((7,), 0.5))
    assert torch.equal(resolve_baseline(torch.ones(7), 7), torch.ones(7))
    assert torch.equal(resolve_baseline(lambda: torch.ones(7) * 2, 7), torch.full((7,), 2.0))
    with pytest.raises(ValueError, match="empty_road"):
        resolve_baseline("empty_road", 7, object())
    with pytest.raises(ValueError, match="baseline must be one of"):
        resolve_baseline("mean", 7)
    with pytest.raises(ValueError, match=r"shape \[7\]"):
        resolve_baseline(torch.ones(3), 7)


def test_object_attributions_sum_slots_and_map_ids():
    attr = torch.arange(14, dtype=torch.float32).view(2, 7)
    ids = torch.tensor([[12, -1], [3, 7]])
    slot_attr, out_ids = object_attributions(attr, LAYOUT, ids)
    torch.testing.assert_close(slot_attr, torch.tensor([[2.0 + 3.0, 0.0], [9.0 + 10, 11.0 + 12]]))
    assert torch.equal(out_ids, ids)
    with pytest.raises(ValueError, match="neighbor_ids"):
        object_attributions(attr, LAYOUT, torch.zeros(2, 3, dtype=torch.long))


def test_aggregate_slots_names_and_sums():
    values = np.arange(14.0).reshape(2, 7)
    agg, names, members = aggregate_slots(values, NAMES, LAYOUT)
    assert members == [[0], [1], [2, 4], [3, 5], [6]]
    assert names == ["ego_speed", "ego_lat", "neighbors_dx", "neighbors_dy", "route_dist"]
    np.testing.assert_allclose(agg[1], [7, 8, 9 + 11, 10 + 12, 13])
    _, generic, _ = aggregate_slots(values, [f"f{i}" for i in range(7)], LAYOUT)
    assert generic[2:4] == ["neighbors_0", "neighbors_1"]


def test_neighbor_slots_validation():
    with pytest.raises(ValueError, match="neighbor_0..neighbor_K-1"):
        neighbor_slots({"neighbor_1": slice(0, 2)})
    with pytest.raises(ValueError, match="equal non-zero widths"):
        neighbor_slots({"neighbor_0": slice(0, 2), "neighbor_1": slice(2, 5)})
    assert neighbor_slots({"ego": slice(0, 3)}) == []


def test_highway_paper_layout_objects_and_markers():
    layout = {
        "ego": slice(0, 2),
        "object_0": slice(2, 4),
        "object_1": slice(4, 6),
        "marker_0": slice(6, 7),
        "marker_1": slice(7, 8),
    }
    names = [
        "ego_vel_s",
        "ego_pos_d",
        "object_0_pos_s",
        "object_0_pos_d",
        "object_1_pos_s",
        "object_1_pos_d",
        "marker_0_type",
        "marker_1_type",
    ]
    assert slot_families(layout) == {"object": [slice(2, 4), slice(4, 6)], "marker": [slice(6, 7), slice(7, 8)]}
    assert neighbor_slots(layout) == [slice(2, 4), slice(4, 6)]
    agg, agg_names, members = aggregate_slots(np.arange(8.0)[None, :], names, layout)
    assert agg_names == ["ego_vel_s", "ego_pos_d", "objects_pos_s", "objects_pos_d", "markers_type"]
    assert members[-1] == [6, 7]
    np.testing.assert_allclose(agg[0], [0, 1, 2 + 4, 3 + 5, 6 + 7])
