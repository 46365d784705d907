"""The versioned env modules the factory builds for the roundabout and merge layouts pass PettingZoo's API test."""

import pytest
from pettingzoo.test import parallel_api_test

from mazone.envs import merge_v0, roundabout_v0


@pytest.mark.parametrize("mod,cfg", [(roundabout_v0, {}), (merge_v0, {"action_type": "meta"})])
def test_layout_parallel_api(mod, cfg):
    parallel_api_test(mod.parallel_env(num_learned=2, max_steps=50, **cfg), num_cycles=60)
