"""One PPO iteration of examples/rllib_shared_policy.py on a local Ray instance (2 env runners)."""

import importlib.util
import pathlib
import sys

import numpy as np
import pytest

pytest.importorskip("ray.rllib", reason="ray[rllib] is not installed (pip install mazone[rllib])")
import ray  # noqa: E402

EXAMPLE = pathlib.Path(__file__).parents[2] / "examples" / "rllib_shared_policy.py"


def load_example():
    spec = importlib.util.spec_from_file_location("rllib_shared_policy", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    # Ray's workers cannot import examples/: ship the env creator and mapping fn by value.
    ray.cloudpickle.register_pickle_by_value(module)
    return module


def module_weights(algo, name):
    return {k: np.array(v, copy=True) for k, v in algo.get_module(name).get_state().items()}


@pytest.mark.slow
def test_one_training_iteration_with_two_env_runners_and_one_shared_policy():
    example = load_example()
    args = example.Args(
        backend="mazone",
        num_learned=2,
        env_config={"max_steps": 60},
        num_env_runners=2,
        rollout_fragment_length=16,
        train_batch_size=64,
        minibatch_size=32,
        num_epochs=1,
        hidden=(32,),
    )
    ray.init(num_cpus=3, include_dashboard=False, log_to_driver=False)
    try:
        algo = example.build_config(args).build_algo()
        try:
            assert algo.env_runner_group.num_healthy_remote_workers() == 2
            before = module_weights(algo, example.SHARED_POLICY)
            result = algo.train()
            after = module_weights(algo, example.SHARED_POLICY)
        finally:
            algo.stop()
    finally:
        ray.shutdown()

    assert result["training_iteration"] == 1
    sampled = result["env_runners"]["num_agent_steps_sampled_lifetime"]
    assert set(sampled) == {"learned_0", "learned_1"}
    assert all(steps > 0 for steps in sampled.values())
    # Both agents feed the one module: it is the only one the learner trained.
    trained = {k for k in result["learners"] if k != "__all_modules__"}
    assert trained == {example.SHARED_POLICY}
    assert before.keys() == after.keys()
    assert any(not np.array_equal(before[k], after[k]) for k in before)


def test_highway_backend_gives_rllib_flat_observations():
    example = load_example()
    env = example.make_env({"backend": "highway", "num_learned": 2, "duration": 2})
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"learned_0", "learned_1"}
    for agent, value in obs.items():
        assert env.observation_space[agent].shape == value.shape == (40,)  # 5 cars x 8 features
    obs, rewards, terminateds, truncateds, _ = env.step({agent: env.action_space[agent].sample() for agent in obs})
    assert "__all__" in terminateds and "__all__" in truncateds
    with pytest.raises(ValueError, match="backend"):
        example.make_env({"backend": "carla"})


class MixedEnding:
    """Two agents; on the first step one crashes while the other times out."""

    metadata = {"name": "mixed_ending"}

    def __init__(self):
        import gymnasium

        self.possible_agents = ["learned_0", "learned_1"]
        self.agents = []
        self.space = gymnasium.spaces.Box(-1, 1, (1,))

    def observation_space(self, agent):
        return self.space

    def action_space(self, agent):
        return self.space

    def reset(self, seed=None, options=None):
        self.agents = list(self.possible_agents)
        return {a: np.zeros(1, np.float32) for a in self.agents}, {}

    def step(self, actions):
        obs = {a: np.zeros(1, np.float32) for a in self.agents}
        self.agents = []
        return (
            obs,
            {"learned_0": -1.0, "learned_1": 0.0},
            {"learned_0": True, "learned_1": False},
            {"learned_0": False, "learned_1": True},
            {},
        )


def test_episode_ends_when_one_agent_crashes_as_the_other_times_out():
    example = load_example()
    env = example.PettingZooEpisodeEnv(MixedEnding())
    env.reset()
    _, _, terminateds, truncateds, _ = env.step({"learned_0": [0.0], "learned_1": [0.0]})
    assert terminateds == {"learned_0": True, "learned_1": False, "__all__": False}
    assert truncateds == {"learned_0": False, "learned_1": True, "__all__": True}
