"""The pretrained policies shipped in mazone/assets load safely and drive their scenario's env."""

import pytest
import torch

import mazone
from mazone.policies.checkpoint import read_checkpoint
from mazone.policies.loader import load_policy, pretrained_path

torch.set_num_threads(1)


@pytest.mark.parametrize(("scenario", "action_type"), [("intersection", "continuous"), ("highway", "meta")])
def test_pretrained_policy_loads_and_acts(scenario, action_type):
    path = pretrained_path(scenario)
    assert path.is_file() and path.stat().st_size < 1_000_000
    data = read_checkpoint(path, scenario=scenario)
    assert data["kind"] == "policy" and "optimizer_state_dict" not in data
    policy = load_policy("pretrained", scenario)
    assert policy.action_type == action_type
    venv = mazone.vector_env(scenario, num_worlds=2, num_learned=2, **policy.checkpoint["train_config"]["env"])
    obs = venv.reset(seed=0)
    mask = venv.action_mask() if policy.discrete else None
    actions = policy.act(obs, action_mask=mask)
    venv.step(actions)
    assert policy.actor(obs).shape == (4, 5 if policy.discrete else 2)


@pytest.mark.slow
def test_pretrained_intersection_policy_crosses_without_crashing():
    """The shipped intersection policy drives 160 trips (seeded) with few collisions (the README's
    500-trip figures: see docs/training.md)."""
    from mazone.policies.eval import evaluate_vector

    result = evaluate_vector(load_policy("pretrained", "intersection"), "intersection", episodes=160, seed=5)
    assert result["episodes"] == 160
    assert result["success_rate"] >= 0.85 and result["collision_rate"] <= 0.05, result


@pytest.mark.slow
def test_pretrained_highway_policy_drives_dense_traffic_without_crashing():
    """The shipped highway (``meta``) policy: 200 trips (seeded) with few collisions at the
    scripted cars' speed (the README's 500-trip figures: see docs/training.md)."""
    from mazone.policies.eval import evaluate_vector

    result = evaluate_vector(load_policy("pretrained", "highway"), "highway", episodes=200, seed=5)
    assert result["episodes"] == 200
    assert result["collision_rate"] <= 0.05 and result["mean_speed_mps"] > 20.5, result


@pytest.mark.parametrize("backend", ["pettingzoo", "vector"])
@pytest.mark.parametrize(
    ("override", "message"),
    [({"action_type": "discrete5"}, "action_type 'discrete5'"), ({"num_neighbors": 4}, "observation features")],
)
def test_eval_refuses_an_env_the_policy_cannot_drive(backend, override, message):
    """A config override that changes the action type or the observation size: a ValueError that
    says so (not an action-shape error from the env after the first step)."""
    from mazone.policies.eval import evaluate, evaluate_vector, policy_env_config

    policy = load_policy("pretrained", "intersection")
    config = {**policy_env_config(policy, None), **override}
    run = evaluate if backend == "pettingzoo" else evaluate_vector
    with pytest.raises(ValueError, match=message):
        run(policy, "intersection", episodes=1, env_config=config)


_BAD_EVAL_ARGS = [
    ({"num_learned": -2}, "num_learned must be an integer >= 1, got -2"),
    ({"num_learned": 0}, "num_learned must be an integer >= 1, got 0"),
    ({"episodes": 0}, "episodes must be an integer >= 1"),
    ({"seed": -1}, "seed must be None or an integer"),
    ({"seed": None}, "seed must be an integer in"),  # a review: None passed the check, failed deeper
]
_BAD_VECTOR_ARGS = [  # the vector backend's world limit
    ({"episodes": 10**12}, "more than the 65536"),
    ({"opponent_fraction": 1e-12}, "need 125000000001 worlds"),
]


@pytest.mark.parametrize(
    ("backend", "kwargs", "message"),
    [("pettingzoo", *case) for case in _BAD_EVAL_ARGS]
    + [("vector", *case) for case in _BAD_EVAL_ARGS + _BAD_VECTOR_ARGS],
)
def test_evaluation_refuses_bad_arguments_before_building_anything(backend, kwargs, message):
    """Found by an audit: the vector backend's world count loop never ended for num_learned < 1
    or a tiny opponent fraction (now a ValueError, checked before any env is built)."""
    from mazone.policies.eval import evaluate, evaluate_vector

    scripted = load_policy("scripted", "intersection")
    args = {"episodes": 4, "seed": 0, "num_learned": 4, "opponents": [scripted], **kwargs}
    run = evaluate if backend == "pettingzoo" else evaluate_vector
    with pytest.raises(ValueError, match=message):
        run(scripted, "intersection", **args)


def test_act_names_a_batch_that_is_not_a_tensor():
    """Found by an audit: a numpy batch or a list gave ``AttributeError: ... has no attribute 'dim'``."""
    import numpy as np

    policy = load_policy("pretrained", "intersection")
    for batch in (np.zeros((3, policy.model.obs_dim), np.float32), [[0.0] * policy.model.obs_dim]):
        with pytest.raises(ValueError, match="obs must be a torch.Tensor"):
            policy.act(batch)
    assert policy.act(torch.zeros(3, policy.model.obs_dim)).shape[0] == 3


@pytest.mark.parametrize(
    ("entry", "value", "message"),
    [
        ("spaces.obs_dim", "abc", "entry 'spaces.obs_dim' must be a positive integer"),
        ("spaces.obs_dim", 7, "the actor could not be rebuilt"),
        ("train_config", "x", "entry 'train_config' must be a table"),
        ("iteration", "3", "entry 'iteration' must be an integer"),
    ],
)
def test_a_checkpoint_with_a_bad_entry_names_the_file_and_the_entry(tmp_path, entry, value, message):
    """Found by an audit: int()'s text without the file, a network layout error, and an
    AttributeError in mazone eval for a string train_config."""
    import copy

    from mazone.policies.checkpoint import CheckpointError, save_atomic

    data = copy.deepcopy(read_checkpoint(pretrained_path("intersection")))
    head, _, key = entry.partition(".")
    if key:
        data[head][key] = value
    else:
        data[head] = value
    path = save_atomic(tmp_path / "bad.pt", data)
    with pytest.raises(CheckpointError, match=f"checkpoint '{path}'.*{message}"):
        load_policy(str(path), "intersection")


@pytest.mark.slow
def test_evaluation_takes_a_numpy_seed():
    """A review found ``seed=np.int64(3)`` passing the argument check and failing in
    ``torch.Generator().manual_seed``."""
    import numpy as np

    from mazone.policies.eval import evaluate_vector

    scripted = load_policy("scripted", "intersection")
    a = evaluate_vector(scripted, "intersection", episodes=4, seed=np.int64(3))
    b = evaluate_vector(scripted, "intersection", episodes=4, seed=3)
    assert a["per_episode"] == b["per_episode"]
