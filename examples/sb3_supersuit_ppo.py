"""Train stable-baselines3 PPO on a mazone PettingZoo env through SuperSuit (shared policy).

SuperSuit turns a ParallelEnv into an SB3 VecEnv with one row per agent:

    env = intersection_v0.parallel_env(num_learned=4)       # fixed agents: no respawn
    env = supersuit.black_death_v3(env)                     # finished cars: zero obs, 0 reward
    vec = supersuit.pettingzoo_env_to_vec_env_v1(env)       # agents -> VecEnv rows
    vec = supersuit.concat_vec_envs_v1(vec, 8, num_cpus=0, base_class="stable_baselines3")

SuperSuit needs the same agents from reset to the end of an episode, which is what mazone's
envs give with their default ``respawn=False`` (cars only leave); ``black_death_v3`` keeps a
finished car's row alive with zero observations until every car is done and the env resets.

    python examples/sb3_supersuit_ppo.py --timesteps 20000 --out runs/sb3_ppo.zip
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import supersuit
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import VecEnv, VecMonitor


@dataclass
class Args:
    backend: str = "mazone"
    """"mazone" (intersection_v0, the batched engine with one world) or "highway" (highway-env)."""
    num_learned: int = 4
    """Learned cars per env: one VecEnv row each."""
    env_config: dict[str, Any] = field(default_factory=dict)
    """Extra keyword arguments for the env constructor."""
    num_vec_envs: int = 4
    """Env copies concatenated into one VecEnv (rows = num_vec_envs * num_learned)."""
    timesteps: int = 4096
    """Total agent steps to train for."""
    n_steps: int = 64
    """Steps per row per PPO rollout."""
    batch_size: int = 256
    """Agent steps per SGD minibatch."""
    seed: int = 0
    """Seed of the envs and of SB3."""
    out: str | None = None
    """Where to save the trained model (.zip), written atomically; None skips saving."""


def make_parallel_env(args: Args) -> Any:
    """The PettingZoo ParallelEnv for ``args.backend`` in fixed-agent mode."""
    if args.backend == "mazone":
        from mazone.envs import intersection_v0

        return intersection_v0.parallel_env(num_learned=args.num_learned, **args.env_config)
    if args.backend == "highway":
        from mazone.envs import highway_env_v0

        return highway_env_v0.parallel_env("intersection-v1", num_learned=args.num_learned, **args.env_config)
    raise ValueError(f"backend must be 'mazone' or 'highway', got {args.backend!r}")


def make_vec_env(args: Args) -> VecEnv:
    """SB3 VecEnv with ``num_vec_envs * num_learned`` rows (black death for finished cars)."""
    env = supersuit.black_death_v3(make_parallel_env(args))
    vec = supersuit.pettingzoo_env_to_vec_env_v1(env)
    vec = supersuit.concat_vec_envs_v1(vec, args.num_vec_envs, num_cpus=0, base_class="stable_baselines3")
    # SuperSuit 3.11's SB3 wrapper forwards seed() to its ConcatVecEnv, which has no seed():
    # seed the copies (seed + i) by resetting the ConcatVecEnv itself; SB3's later reset() without
    # a seed continues their random streams.
    vec.venv.reset(seed=args.seed)
    return VecMonitor(vec)


def build_model(args: Args) -> PPO:
    """An untrained PPO ("MlpPolicy", shared by every row) on :func:`make_vec_env`."""
    vec = make_vec_env(args)
    set_random_seed(args.seed)  # PPO(seed=...) would call the failing vec.seed()
    return PPO(
        "MlpPolicy",
        vec,
        n_steps=args.n_steps,
        batch_size=args.batch_size,
        n_epochs=4,
        device="cpu",
        verbose=0,
    )


def train(args: Args, model: PPO | None = None) -> tuple[PPO, dict[str, Any]]:
    """Train ``model`` (or a new one) for ``args.timesteps`` agent steps; return it, a summary."""
    model = model if model is not None else build_model(args)
    vec = model.get_env()
    start = time.perf_counter()
    model.learn(total_timesteps=args.timesteps)
    wall = time.perf_counter() - start
    vec.close()
    summary = {
        "agent_steps": int(model.num_timesteps),
        "wall_s": wall,
        "agent_steps_per_s": model.num_timesteps / wall,
        "rows": vec.num_envs,
    }
    return model, summary


def save_atomically(model: PPO, path: str) -> None:
    """Write the SB3 zip next to ``path`` and move it into place in one step."""
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".zip", dir=directory)
    os.close(fd)
    try:
        model.save(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def parse_args() -> Args:
    defaults = Args()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backend", choices=("mazone", "highway"), default=defaults.backend)
    parser.add_argument("--num-learned", type=int, default=defaults.num_learned)
    parser.add_argument("--env-config", type=json.loads, default={}, help="JSON object")
    parser.add_argument("--num-vec-envs", type=int, default=defaults.num_vec_envs)
    parser.add_argument("--timesteps", type=int, default=defaults.timesteps)
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--out", default=None)
    ns = parser.parse_args()
    return Args(
        backend=ns.backend,
        num_learned=ns.num_learned,
        env_config=ns.env_config,
        num_vec_envs=ns.num_vec_envs,
        timesteps=ns.timesteps,
        seed=ns.seed,
        out=ns.out,
    )


def main() -> None:
    torch.set_num_threads(1)
    args = parse_args()
    model, summary = train(args)
    if args.out:
        save_atomically(model, args.out)
    print(json.dumps({"args": asdict(args), **summary}))


if __name__ == "__main__":
    main()
