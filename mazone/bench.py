"""``mazone bench``: throughput and memory of the engine, and highway-env measured in the same run.

Figures:

- ``vector_env``: learned-agent-steps/s and vehicle-steps/s (alive vehicles x steps / wall s) of
  ``mazone.vector_env`` with random actions, for both scenarios at several ``num_worlds``
  (observations and rewards included, ``final_observation`` off as in training), and the
  intersection at the largest ``num_worlds`` with the engine's ``compile`` key (``build_s``).
- ``pettingzoo``: env steps/s of the single-world ``parallel_env`` (4 learned + 8 scripted), eager
  and with the engine's ``compile`` key (``build_s``: building, the first reset and step,
  which include the compilation), each in a fresh process.
- ``memory``: peak resident memory growth for building and stepping 4096 intersection worlds (in a
  fresh process).
- ``reference``: highway-env's ``intersection-v1`` with 4 controlled cars (random continuous
  actions), and mazone's simulated agent-seconds per wall second divided by highway-env's.
- ``training``: agent-steps/s of ``mazone train``'s intersection default in its PPO phase
  (collection + rsl-rl's PPO update + the anchor steps, per iteration; a DAgger-free start, 2
  warm-up iterations, then ``iterations`` timed ones), at torch's default thread count as
  ``mazone train`` runs it, in a fresh process (``build_s``: building the runner, which compiles
  the engine where the config's ``compile`` is set, as the intersection default's is).

Every rate is the median of 3 timed blocks (each block's figure is reported too). Timings on
shared machines are noisy: compare ratios measured in one run.
"""

from __future__ import annotations

import argparse
import gc
import json
import resource
import sys
import time
from typing import Any

import numpy as np
import torch


def _rss_mb() -> float:
    """Peak resident memory [MiB] of this process's address space: ``VmHWM`` of
    ``/proc/self/status`` where there is one (``ru_maxrss`` carries the parent's peak at the fork
    over into an exec'd child, so a fresh benchmark process would start at the parent's peak)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 1024.0  # bytes on macOS, else KiB


def _median(xs: list[float]) -> float:
    return float(np.median(xs))


def bench_vector(
    scenario: str,
    num_worlds: int,
    num_learned: int,
    steps: int,
    seed: int = 0,
    repeats: int = 3,
    compile: bool = False,  # noqa: A002
) -> dict[str, Any]:
    """Time ``repeats`` blocks of ``steps`` random-action steps of ``vector_env``; the rates are the
    medians over the blocks, each rate on its own (``blocks_agent_steps_per_s``: every block's
    figure). ``compile``: the engine's ``compile`` key (``build_s``: building, the reset and 3
    warm-up steps, which include the compilation)."""
    import mazone

    start = time.perf_counter()
    env = mazone.vector_env(
        scenario, num_worlds=num_worlds, num_learned=num_learned, final_observation=False, compile=compile
    )
    env.reset(seed=seed)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(3):
        env.step(torch.rand(env.num_envs, 2, generator=gen) * 2 - 1)
    build_s = time.perf_counter() - start
    walls, veh_rates, vehicles_all = [], [], 0
    for _ in range(repeats):
        vehicles = 0
        start = time.perf_counter()
        for _ in range(steps):
            env.step(torch.rand(env.num_envs, 2, generator=gen) * 2 - 1)
            vehicles += int(env.world.state.alive.sum())
        wall = time.perf_counter() - start
        walls.append(wall)
        veh_rates.append(vehicles / wall)
        vehicles_all += vehicles
    rates = [steps * env.num_envs / w for w in walls]
    agent = _median(rates)
    return {
        "scenario": scenario,
        "num_worlds": num_worlds,
        "num_learned": num_learned,
        "compile": compile,
        "build_s": build_s,
        "steps": steps,
        "repeats": repeats,
        "wall_s": sum(walls),
        "steps_per_s": agent / env.num_envs,
        "agent_steps_per_s": agent,
        "blocks_agent_steps_per_s": rates,
        "vehicle_steps_per_s": _median(veh_rates),
        "mean_vehicles_per_world": vehicles_all / (steps * repeats) / num_worlds,
        "sim_agent_seconds_per_wall_s": agent * env.dt,
    }


def bench_pettingzoo(
    scenario: str,
    steps: int,
    seed: int = 0,
    compile: bool = False,  # noqa: A002
    repeats: int = 3,
) -> dict[str, Any]:
    """Env steps/s of the single-world PettingZoo env with 4 learned and 8 scripted slots: the
    median of ``repeats`` blocks of ``steps`` steps (``blocks_env_steps_per_s``: every block's
    figure; ``compile``: the engine's ``compile`` key; ``build_s`` includes the compilation)."""
    from mazone.envs.driving import DrivingParallelEnv

    start = time.perf_counter()
    env = DrivingParallelEnv(scenario, num_learned=4, num_scripted=8, respawn=True, max_steps=100_000, compile=compile)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents})  # the first step compiles
    build = time.perf_counter() - start
    walls = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(steps):
            env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents})
        walls.append(time.perf_counter() - start)
    rates = [steps / w for w in walls]
    return {
        "scenario": scenario,
        "compile": compile,
        "env_steps_per_s": _median(rates),
        "blocks_env_steps_per_s": rates,
        "steps": steps,
        "repeats": repeats,
        "wall_s": sum(walls),
        "build_s": build,
    }


def _run_fresh(code: str, what: str) -> dict[str, Any]:
    """Run ``code`` (which prints its result as a JSON line last) in a fresh Python process; its
    result, or ``RuntimeError`` naming ``what`` with the process's error output."""
    import subprocess

    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"{what} failed:\n{proc.stderr[-2000:]}")
    lines = proc.stdout.strip().splitlines()
    if not lines:
        raise RuntimeError(f"{what} printed nothing")
    return json.loads(lines[-1])


def bench_pettingzoo_fresh(scenario: str, steps: int, compile: bool, repeats: int, threads: int) -> dict[str, Any]:  # noqa: A002
    """:func:`bench_pettingzoo` in a fresh Python process: in one process the figures of an env
    depend on what ran before (after the 1,024-world batches small ops ran 1.3-2.4x slower; a
    compiled highway env after a compiled intersection env 10-15 % slower)."""
    code = (
        "import json, sys, torch\n"
        f"torch.set_num_threads({int(threads)})\n"
        "from mazone.bench import bench_pettingzoo\n"
        f"res = bench_pettingzoo({scenario!r}, {int(steps)}, compile={bool(compile)}, repeats={int(repeats)})\n"
        "print(json.dumps(res))\n"
    )
    return _run_fresh(code, f"single-world benchmark of {scenario!r} (compile={compile})")


def bench_memory(num_worlds: int = 4096, steps: int = 5) -> dict[str, Any]:
    """Peak RSS growth [MiB] of building and stepping ``num_worlds`` intersection worlds."""
    import mazone

    gc.collect()
    before = _rss_mb()
    env = mazone.vector_env("intersection", num_worlds=num_worlds, num_learned=8, final_observation=False)
    env.world.reset(seed=0, warmup_s=1.0)
    env._ready = True
    for _ in range(steps):
        env.step(torch.rand(env.num_envs, 2) * 2 - 1)
    return {"num_worlds": num_worlds, "peak_rss_growth_mib": _rss_mb() - before, "peak_rss_mib": _rss_mb()}


def bench_memory_fresh(num_worlds: int = 4096, steps: int = 5, threads: int = 1) -> dict[str, Any]:
    """:func:`bench_memory` in a fresh Python process with ``threads`` torch threads (the growth is
    measured from the process's peak so far: after the other benchmarks, that peak would hide part
    of it)."""
    code = (
        "import json, torch\n"
        f"torch.set_num_threads({int(threads)})\n"
        "from mazone.bench import bench_memory\n"
        f"res = bench_memory({int(num_worlds)}, {int(steps)})\n"
        "res['torch_threads'] = torch.get_num_threads()\n"
        "print(json.dumps(res))\n"
    )
    return _run_fresh(code, "memory benchmark")


def bench_training(iterations: int = 5, threads: int | None = None, **overrides: Any) -> dict[str, Any]:
    """Agent-steps/s of the intersection training default's PPO iterations (``overrides``: config
    fields, e.g. smaller sizes for a smoke run); medians over ``iterations`` timed iterations after
    2 warm-up ones, from a DAgger-free start (the anchor steps still run)."""
    from mazone.policies.config import default_config
    from mazone.policies.runner import SelfPlayRunner, make_env

    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
        raise ValueError(f"iterations must be an integer >= 1 (got {iterations!r})")
    if "imitation_iterations" in overrides:
        raise ValueError("bench_training times PPO iterations: imitation_iterations cannot be overridden")
    before = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        cfg = default_config("intersection").replace(imitation_iterations=0, **overrides)
        start = time.perf_counter()
        runner = SelfPlayRunner(make_env(cfg), cfg, out_dir=None)
        build_s = time.perf_counter() - start
        runner.log_fn = lambda *a, **k: None
        runner.learn(2)
        runner.learn(iterations)
        recs = runner.history[2:]
        return {
            "scenario": "intersection",
            "torch_threads": torch.get_num_threads(),
            "num_worlds": cfg.num_worlds,
            "num_learned": cfg.num_learned,
            "compile": cfg.compile,
            "build_s": build_s,
            "num_steps_per_env": cfg.num_steps_per_env,
            "samples_per_iteration": cfg.num_worlds * cfg.num_learned * cfg.num_steps_per_env,
            "iterations": len(recs),
            "agent_steps_per_s": _median([r["agent_steps_per_s"] for r in recs]),
            "iterations_agent_steps_per_s": [r["agent_steps_per_s"] for r in recs],
            "collect_agent_steps_per_s": _median([r["collect_agent_steps_per_s"] for r in recs]),
            "collect_s": _median([r["collect_s"] for r in recs]),
            "update_s": _median([r["learn_s"] for r in recs]),
        }
    finally:
        torch.set_num_threads(before)


def bench_training_fresh(iterations: int, threads: int, **overrides: Any) -> dict[str, Any]:
    """:func:`bench_training` in a fresh Python process (not after the large engine batches)."""
    code = (
        "import json\n"
        "from mazone.bench import bench_training\n"
        f"res = bench_training({int(iterations)}, {int(threads)}, **json.loads({json.dumps(json.dumps(overrides))}))\n"
        "print(json.dumps(res))\n"
    )
    return _run_fresh(code, "training benchmark")


_DEFAULT_THREADS = torch.get_num_threads()
"""torch's thread count when this module was imported (before ``--threads``): the one
``mazone train`` runs with unless told otherwise."""


BENCH_SCENARIOS = ("intersection", "highway")
"""Scenarios ``mazone bench`` measures unless ``--scenario`` names others: the two whose figures
the benchmark history reports."""


def run(quick: bool = False, threads: int = 1, scenarios: tuple[str, ...] = BENCH_SCENARIOS) -> dict[str, Any]:
    """Every figure of ``mazone bench`` for ``scenarios`` (the speed-up over highway-env and the
    compiled engine's figure with ``"intersection"`` among them: highway-env's reference is its
    intersection)."""
    torch.set_num_threads(threads)
    worlds = [64, 256, 1024] if not quick else [16, 64]
    steps = 30 if not quick else 10
    out: dict[str, Any] = {"torch_threads": torch.get_num_threads()}
    # The single-world env in fresh processes (see bench_pettingzoo_fresh).
    modes = (False, True) if not quick else (False,)  # --quick skips the one-off compilation
    out["pettingzoo"] = [
        bench_pettingzoo_fresh(s, 200 if not quick else 20, c, 3 if not quick else 1, threads)
        for c in modes
        for s in scenarios
    ]
    out["vector_env"] = []
    for scenario in scenarios:
        for w in worlds:
            out["vector_env"].append(bench_vector(scenario, w, 8, steps, repeats=3 if not quick else 1))
            print(
                f"# vector_env {scenario} W={w}: {out['vector_env'][-1]['agent_steps_per_s']:.0f} agent-steps/s",
                file=sys.stderr,
            )
    if not quick and "intersection" in scenarios:  # the compiled engine at the largest batch (a one-off compile)
        out["vector_env"].append(bench_vector("intersection", worlds[-1], 8, steps, compile=True))
        print(
            f"# vector_env intersection W={worlds[-1]} compiled: "
            f"{out['vector_env'][-1]['agent_steps_per_s']:.0f} agent-steps/s",
            file=sys.stderr,
        )
    if "intersection" in scenarios:
        from mazone.bench_reference import measure_highway_env

        ref = measure_highway_env(num_agents=4, steps=20 if not quick else 3)
        out["reference_highway_env"] = {k: v for k, v in ref.items() if k != "config"}
        out["reference_highway_env"]["env_id"] = ref["config"]["env_id"]
        best = max(
            (r for r in out["vector_env"] if r["scenario"] == "intersection"),
            key=lambda r: r["sim_agent_seconds_per_wall_s"],
        )
        out["speedup_sim_agent_seconds_vs_highway_env"] = (
            best["sim_agent_seconds_per_wall_s"] / ref["sim_agent_seconds_per_wall_s"]
        )
        out["speedup_config"] = {
            "mazone": {k: best[k] for k in ("num_worlds", "num_learned", "compile")},
            "highway_env": "intersection-v1, 4 controlled",
        }
    if not quick:
        out["memory"] = bench_memory_fresh(threads=threads)
    small = {"num_worlds": 16, "num_steps_per_env": 4, "compile": False} if quick else {}
    out["training"] = bench_training_fresh(5 if not quick else 1, _DEFAULT_THREADS, **small)
    print(f"# training: {out['training']['agent_steps_per_s']:.0f} agent-steps/s", file=sys.stderr)
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mazone.scenarios.registry import scenario_names

    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--scenario",
        dest="scenarios",
        nargs="+",
        choices=scenario_names(),
        default=list(BENCH_SCENARIOS),
        help=f"scenarios of the engine figures (default: {' '.join(BENCH_SCENARIOS)})",
    )
    parser.add_argument("--quick", action="store_true", help="small sizes (a smoke run, not for reporting)")
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch CPU threads of the engine figures (default 1; the training figure runs at torch's default, "
        "as mazone train does)",
    )


def main(args: argparse.Namespace) -> int:
    if args.threads < 1:
        print(f"mazone bench: error: --threads must be >= 1, got {args.threads}", file=sys.stderr)
        return 2
    res = run(quick=args.quick, threads=args.threads, scenarios=tuple(args.scenarios))
    if args.json:
        print(json.dumps(res))  # one line, as `mazone eval --json`
    else:
        for r in res["vector_env"]:
            mode = "compile" if r.get("compile") else "eager"
            print(
                f"vector_env {r['scenario']:12s} W={r['num_worlds']:5d} {mode:7s}: "
                f"{r['agent_steps_per_s']:10.0f} agent-steps/s "
                f"{r['vehicle_steps_per_s']:10.0f} vehicle-steps/s"
            )
        for r in res["pettingzoo"]:
            mode = "compile" if r["compile"] else "eager"
            print(f"pettingzoo {r['scenario']:12s} {mode:7s}: {r['env_steps_per_s']:.0f} env steps/s")
        if "reference_highway_env" in res:
            ref = res["reference_highway_env"]
            print(
                f"highway-env intersection-v1 (4 agents): {ref['sim_agent_seconds_per_wall_s']:.1f} sim agent-s "
                "per wall s"
            )
            speedup = res["speedup_sim_agent_seconds_vs_highway_env"]
            print(f"speed-up (sim agent-seconds per wall second): {speedup:.0f}x")
        if "memory" in res:
            print(f"memory, 4096 worlds: +{res['memory']['peak_rss_growth_mib']:.0f} MiB peak RSS")
        tr = res["training"]
        print(
            f"training (intersection default, {tr['num_worlds']} worlds x {tr['num_steps_per_env']} steps, "
            f"PPO phase, {tr['torch_threads']} threads{', compiled engine' if tr['compile'] else ''}): "
            f"{tr['agent_steps_per_s']:.0f} agent-steps/s (collection {tr['collect_agent_steps_per_s']:.0f}; "
            f"build {tr['build_s']:.1f} s)"
        )
    return 0
