"""Bad input found by fuzzing: each case is a clear ValueError (or works), never a traceback from
inside PettingZoo or torch, and never a corrupted env."""

import numpy as np
import pytest
import torch

import mazone
from mazone.envs import highway_v0, intersection_v0

torch.set_num_threads(1)


def test_aec_none_for_a_live_agent_and_an_action_for_a_finished_one():
    env = intersection_v0.env(num_learned=2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action of learned_0 is None"):
        env.step(None)
    a = np.zeros(2, np.float32)
    env.step(a)  # the refused call left nothing in the buffer: the cycle goes on
    env.step(a)
    env = intersection_v0.env(num_learned=2, max_steps=1)
    env.reset(seed=0)
    env.step(a)
    env.step(a)  # both truncated now
    with pytest.raises(ValueError, match="learned_0 is truncated"):
        env.step(a)
    env.step(None)  # still usable: None removes the finished agent
    assert env.agents == ["learned_1"]


def test_parallel_actions_must_be_a_dict_and_bfloat16_is_accepted():
    env = intersection_v0.parallel_env(num_learned=2)
    env.reset(seed=0)
    for bad in (None, [np.zeros(2)]):
        with pytest.raises(ValueError, match="actions must be a dict"):
            env.step(bad)
    with pytest.raises(ValueError, match="action of learned_0 is None"):
        env.step({a: None for a in env.agents})
    zeros = {a: torch.zeros(2) for a in env.agents}
    ref = intersection_v0.parallel_env(num_learned=2)
    ref.reset(seed=0)
    got = env.step({a: torch.zeros(2, dtype=torch.bfloat16) for a in env.agents})[0]
    want = ref.step(zeros)[0]
    assert all(np.array_equal(got[a], want[a]) for a in want)


def test_config_values_that_used_to_crash_later():
    with pytest.raises(ValueError, match="config key 'routes' = None"):
        intersection_v0.parallel_env(routes=None)
    with pytest.raises(ValueError, match="'num_neighbors' = 1 is out of range .*car_radar_3"):
        highway_v0.parallel_env(num_neighbors=1, observation="carintersect")
    env = highway_v0.parallel_env(num_neighbors=1, observation="carintersect", carintersect_features=["car_radar_1"])
    obs, _ = env.reset(seed=0)
    assert all(np.isfinite(o).all() for o in obs.values())
    for observation in ("bev", "vector+bev"):  # scripted traffic only, with a raster observation
        venv = mazone.vector_env("intersection", num_worlds=2, num_learned=0, observation=observation)
        venv.reset()
        venv.step(torch.zeros(0, 2))


def test_vector_actions_sparse_meta_and_float8():
    venv = mazone.vector_env("highway", num_worlds=2, num_learned=2, action_type="meta")
    venv.reset()
    for bad in (torch.zeros(4, dtype=torch.long).to_sparse(), torch.zeros(4, device="meta")):
        with pytest.raises(ValueError, match="dense tensor with data"):
            venv.step(bad)
    venv.step(torch.ones(4).to(torch.float8_e4m3fn))  # float8 indices: exact in float32


def test_numpy_scalars_are_accepted_as_config_numbers():
    """Found by an audit: ``np.int64`` / ``np.float32`` values (a sweep over ``np.arange``) were
    refused as "must be a number" while ``np.float64`` passed; they are stored as int / float."""
    from mazone.envs import intersection_v0
    from mazone.policies.config import TrainConfig

    cfg = intersection_v0.parallel_env(num_learned=np.int64(2), traffic_density=np.float32(0.25)).unwrapped.config
    assert (cfg.num_learned, cfg.traffic_density) == (2, 0.25)
    assert type(cfg.num_learned) is int and type(cfg.traffic_density) is float
    assert type(TrainConfig().replace(num_worlds=np.int64(8)).num_worlds) is int
    # a whole-number numpy float for an integer key is an int too (a review found 2.0 crash in torch)
    assert type(intersection_v0.parallel_env(num_learned=np.float32(2.0)).unwrapped.config.num_learned) is int
    assert type(TrainConfig().replace(num_worlds=np.float32(8)).num_worlds) is int
    with pytest.raises(ValueError, match="'num_learned' must be an integer"):
        intersection_v0.parallel_env(num_learned=np.float32(2.5))
    with pytest.raises(ValueError, match="'num_learned' must be a number"):
        intersection_v0.parallel_env(num_learned=np.bool_(True))


@pytest.mark.parametrize("device", ["gpu", "mps", "meta"] + ([] if torch.cuda.is_available() else ["cuda"]))
def test_bad_or_absent_devices_are_value_errors_for_the_engine_and_the_policy_loader(device):
    """Found by an audit: ``load_policy(..., device=...)`` raised torch's RuntimeError /
    AssertionError, and ``vector_env`` torch's errors for mps and meta."""
    from mazone.policies.loader import load_policy

    with pytest.raises(ValueError, match=f"device.*{device}"):
        mazone.vector_env("intersection", num_worlds=2, device=device)
    with pytest.raises(ValueError, match=f"device.*{device}"):
        load_policy("pretrained", "intersection", device=device)


def test_vector_env_checks_final_observation_and_needs_a_reset_for_vehicle_ids():
    """Found by an audit: ``final_observation='no'`` was accepted, ``vehicle_ids()`` before
    ``reset()`` returned -1s where the other accessors raise."""
    with pytest.raises(ValueError, match="final_observation must be a bool"):
        mazone.vector_env("intersection", num_worlds=2, final_observation="no")
    env = mazone.vector_env("intersection", num_worlds=2)
    with pytest.raises(RuntimeError, match="call reset"):
        env.vehicle_ids()
    env.reset(seed=0)
    assert env.vehicle_ids().shape == (env.num_envs,)


def test_parallel_step_before_reset_is_an_error_and_after_the_last_agent_an_empty_step():
    """Found by an audit: ``step({})`` before ``reset()`` returned five empty dicts. After the
    last agent finished, ``step({})`` stays an empty step (SuperSuit's black death ends with it)."""
    env = intersection_v0.parallel_env(num_learned=1, max_steps=3)
    with pytest.raises(RuntimeError, match="call reset"):
        env.step({})
    env.reset(seed=0)
    while env.agents:
        env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert env.step({}) == ({}, {}, {}, {}, {})


def test_ragged_and_meta_actions_name_the_agent():
    """Found by an audit: numpy's "setting an array element with a sequence" without the agent,
    and torch's "Cannot copy out of meta tensor"."""
    env = intersection_v0.parallel_env(num_learned=2)
    env.reset(seed=0)
    for bad in ([[0.0], [0.0, 1.0]], torch.zeros(2, device="meta")):
        act = {a: np.zeros(2, np.float32) for a in env.agents}
        act[env.agents[0]] = bad
        with pytest.raises(ValueError, match=f"action of {env.agents[0]}"):
            env.step(act)


@pytest.mark.parametrize("value", ["8", None, [8]])
def test_num_neighbors_of_a_wrong_type_with_the_carintersect_radar(value):
    """The radar's bound on num_neighbors is checked after the key's own type check (it compared
    an int with the string and raised TypeError)."""
    with pytest.raises(ValueError, match="config key 'num_neighbors' must be a number"):
        intersection_v0.parallel_env(observation="carintersect", num_neighbors=value)


def test_numpy_reward_weights_and_array_choices():
    env = intersection_v0.parallel_env(reward={"progress": np.float32(1.0), "collision": np.int64(-5)})
    assert env.config.reward == {"progress": 1.0, "collision": -5}
    assert all(type(w) in (int, float) for w in env.config.reward.values())
    with pytest.raises(ValueError, match="config key 'action_type' = .* is not valid; choose one of"):
        intersection_v0.parallel_env(action_type=np.array(["continuous", "meta"]))


def test_vector_env_takes_path_objects_and_any_case_of_toml(tmp_path):
    from pathlib import Path

    path = tmp_path / "upper.TOML"
    path.write_text('scenario = "intersection"\nnum_learned = 2\n')
    for arg in (path, str(path), Path(str(path))):
        venv = mazone.vector_env(arg, num_worlds=2)
        assert venv.num_envs == 4
    with pytest.raises(ValueError, match="scenario must be a scenario name, a TOML file path or a ScenarioConfig"):
        mazone.vector_env(["intersection"])


def test_out_of_box_actions_are_clipped_with_one_warning():
    import warnings

    env = intersection_v0.parallel_env(num_learned=2)
    env.reset(seed=0)
    with pytest.warns(UserWarning, match=r"action of learned_0 = \[5.0, 0.0\] is outside .* clipped"):
        env.step({a: np.array([5.0, 0.0], np.float32) for a in env.agents})
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once per env
        env.step({a: np.array([5.0, 0.0], np.float32) for a in env.agents})
    clipped = intersection_v0.parallel_env(num_learned=2)
    clipped.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # in range: no warning
        clipped.step({a: np.array([1.0, 0.0], np.float32) for a in clipped.agents})
    venv = mazone.vector_env("intersection", num_worlds=2, num_learned=2)
    venv.reset(seed=0)
    acts = torch.zeros(venv.num_envs, 2)
    acts[3, 1] = -1.5
    with pytest.warns(UserWarning, match=r"actions of rows \[3\] are outside"):
        venv.step(acts)
