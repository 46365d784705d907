"""Train one shared PPO policy for every learned car with Ray RLlib (``pip install mazone[rllib]``).

The env is registered through RLlib's ``ParallelPettingZooEnv`` wrapper and every agent
(``learned_0``, ``learned_1``, ...) is mapped to the single module ``"shared"``, so all cars
train one network. Sampling runs in ``--num-env-runners`` Ray actors; on a multi-node cluster
start Ray on every node (``ray start --head`` / ``ray start --address=HEAD:6379``) and run this
script on the head with ``--address auto``: env runners spread over the nodes.

    python examples/rllib_shared_policy.py --iterations 20 --num-env-runners 4
    python examples/rllib_shared_policy.py --backend highway   # highway-env's own intersection

Backends:
    mazone   ``mazone.envs.intersection_v0`` (mazone's batched engine, one world per env).
    highway  ``mazone.envs.highway_env_v0`` around highway-env's ``intersection-v1``
             (observations flattened from ``[vehicles, features]`` to one vector).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass, field
from typing import Any

import ray
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
from ray.tune.registry import register_env

ENV_NAME = "mazone_pettingzoo"
SHARED_POLICY = "shared"


@dataclass
class Args:
    backend: str = "mazone"
    """Which PettingZoo env to train on: "mazone" (intersection_v0) or "highway" (highway-env)."""
    num_learned: int = 4
    """Learned cars per env (highway-env's intersection places at most 4)."""
    env_config: dict[str, Any] = field(default_factory=dict)
    """Extra keyword arguments for the env constructor (scenario / highway-env config keys)."""
    num_env_runners: int = 2
    """Ray actors that step env copies in parallel (one CPU each)."""
    rollout_fragment_length: int = 50
    """Env steps each runner collects per sample call."""
    train_batch_size: int = 400
    """Agent steps per training iteration (all agents share the batch)."""
    minibatch_size: int = 100
    """Agent steps per SGD minibatch."""
    num_epochs: int = 2
    """Passes over each batch."""
    lr: float = 3e-4
    """Adam learning rate."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the policy and value MLPs."""
    iterations: int = 1
    """Training iterations to run."""
    seed: int = 0
    """Seed of RLlib's runners and learner."""
    address: str | None = None
    """Ray cluster address ("auto" on a cluster node); None starts a local Ray instance."""


class PettingZooEpisodeEnv(ParallelPettingZooEnv):
    """``ParallelPettingZooEnv`` that ends RLlib's episode when the PettingZoo env has no agents.

    RLlib's wrapper sets ``"__all__"`` to "every agent in this step's dict is terminated" (and
    the same for truncated), so a last step where one car crashes while another times out ends
    neither; this marks such a step truncated for the episode (each agent keeps its own flags).
    """

    def step(self, action_dict: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        obs, rewards, terminateds, truncateds, infos = super().step(action_dict)
        if not self.par_env.agents and not terminateds["__all__"]:
            truncateds["__all__"] = True
        return obs, rewards, terminateds, truncateds, infos


def make_env(env_config: dict[str, Any]) -> ParallelPettingZooEnv:
    """RLlib env creator: the chosen mazone PettingZoo env inside :class:`PettingZooEpisodeEnv`."""
    config = dict(env_config)
    backend = config.pop("backend")
    if backend == "highway":
        import supersuit

        from mazone.envs import highway_env_v0

        env = supersuit.flatten_v0(highway_env_v0.parallel_env("intersection-v1", **config))
    elif backend == "mazone":
        from mazone.envs import intersection_v0

        env = intersection_v0.parallel_env(**config)
    else:
        raise ValueError(f"backend must be 'mazone' or 'highway', got {backend!r}")
    return PettingZooEpisodeEnv(env)


def map_to_shared(agent_id: str, episode: Any = None, **kwargs: Any) -> str:
    """Every learned car uses the one shared policy."""
    return SHARED_POLICY


def build_config(args: Args) -> PPOConfig:
    """PPO on the registered env with one shared module and ``args.num_env_runners`` runners."""
    register_env(ENV_NAME, make_env)
    env_config = {"backend": args.backend, "num_learned": args.num_learned, **args.env_config}
    return (
        PPOConfig()
        .environment(ENV_NAME, env_config=env_config)
        .env_runners(
            num_env_runners=args.num_env_runners,
            num_envs_per_env_runner=1,
            rollout_fragment_length=args.rollout_fragment_length,
            num_cpus_per_env_runner=1,
        )
        .multi_agent(policies={SHARED_POLICY}, policy_mapping_fn=map_to_shared)
        .rl_module(
            rl_module_spec=MultiRLModuleSpec(rl_module_specs={SHARED_POLICY: RLModuleSpec()}),
            model_config=DefaultModelConfig(fcnet_hiddens=list(args.hidden)),
        )
        .training(
            train_batch_size_per_learner=args.train_batch_size,
            minibatch_size=args.minibatch_size,
            num_epochs=args.num_epochs,
            lr=args.lr,
        )
        .debugging(seed=args.seed)
    )


def summarize(result: dict[str, Any]) -> dict[str, Any]:
    """The few numbers worth printing from one RLlib result dict."""
    runners = result.get("env_runners", {})
    return {
        "iteration": result.get("training_iteration"),
        "env_steps_sampled": runners.get("num_env_steps_sampled_lifetime"),
        "agent_steps_sampled": runners.get("num_agent_steps_sampled_lifetime"),
        "episode_return_mean": runners.get("episode_return_mean"),
        "time_this_iter_s": result.get("time_this_iter_s"),
    }


def parse_args() -> Args:
    defaults = Args()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backend", choices=("mazone", "highway"), default=defaults.backend)
    parser.add_argument("--num-learned", type=int, default=defaults.num_learned)
    parser.add_argument("--env-config", type=json.loads, default={}, help="JSON object")
    parser.add_argument("--num-env-runners", type=int, default=defaults.num_env_runners)
    parser.add_argument("--train-batch-size", type=int, default=defaults.train_batch_size)
    parser.add_argument("--iterations", type=int, default=defaults.iterations)
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--address", default=None, help='Ray address, e.g. "auto"')
    ns = parser.parse_args()
    return Args(
        backend=ns.backend,
        num_learned=ns.num_learned,
        env_config=ns.env_config,
        num_env_runners=ns.num_env_runners,
        train_batch_size=ns.train_batch_size,
        iterations=ns.iterations,
        seed=ns.seed,
        address=ns.address,
    )


def main() -> None:
    args = parse_args()
    ray.init(address=args.address)
    algo = build_config(args).build_algo()
    try:
        for _ in range(args.iterations):
            print(json.dumps(summarize(algo.train())))
        print(json.dumps({"args": asdict(args), "checkpoint": str(algo.save().checkpoint.path)}))
    finally:
        algo.stop()
        ray.shutdown()


if __name__ == "__main__":
    main()
