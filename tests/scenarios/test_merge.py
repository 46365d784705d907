"""The merge layout: the ramp joins the right lane, scripted traffic merges without collisions."""

import pytest
import torch

import mazone


@pytest.mark.slow
def test_merge_ramp_joins_the_right_lane():
    venv = mazone.vector_env("merge", num_worlds=4, num_learned=3)
    conf = venv.world.scenario.conflicts
    assert conf.exists[2, 1] and conf.b_has_priority[2, 1] and not conf.b_has_priority[1, 2]
    assert not conf.exists[0].any()
    venv.reset(seed=0)
    events = torch.zeros(5, dtype=torch.long)
    for _ in range(300):
        _, _, _, _, info = venv.step(venv.scripted_actions())
        events += torch.bincount(info["event"], minlength=5)
    assert events[3] >= 6
    assert venv.world.stats["scripted_exited"] > 20


@pytest.mark.slow
def test_merge_scripted_traffic_has_no_collisions():
    """Right-lane cars follow a ramp car they yield to (their lane has no stop line to hold at),
    and MOBIL does not change into the right lane along the merge section (it cannot see the
    merging cars): before both, this run had 20-30 scripted collisions."""
    venv = mazone.vector_env("merge", num_worlds=32, num_learned=0)
    venv.reset(seed=1)
    for _ in range(600):  # 32 simulated minutes
        venv.step(torch.zeros(0, 2))
    stats = venv.world.stats
    assert stats["scripted_collisions"] == 0
    assert stats["scripted_exited"] > 500 and stats["lane_changes"] > 50
    # Its controllers look at the 16 nearest cars (10 missed a car standing 90 m ahead in the lane
    # behind the ramp's queue); the other layouts keep 10.
    assert venv.world.nb.idx.shape[0] == 16
    assert mazone.vector_env("highway", num_worlds=2).world.nb.idx.shape[0] == 10
