"""Rollout fingerprints: the same seeds must give the same episodes across a refactor.

Each case builds an env, steps it with seeded actions and hashes the whole state, observations,
rewards, terminations and traffic counts of every step. ``--write FILE`` records the hashes,
``--check FILE`` compares (exit 1 on a difference, naming the cases). Hashes depend on the CPU's
floating-point paths (vector width) and on the native kernels being built, so a file is only
comparable on the machine that wrote it.

    python benchmarks/golden.py --write /tmp/golden.json
    python benchmarks/golden.py --check /tmp/golden.json [--only intersection]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys

import numpy as np
import torch

import mazone

STATE_FIELDS = ("x", "y", "speed", "heading", "alive", "route", "s")


def _state_bytes(env: object) -> list[bytes]:
    st = env.world.state  # type: ignore[attr-defined]
    out = []
    for name in STATE_FIELDS:
        t = getattr(st, name, None)
        if isinstance(t, torch.Tensor):
            out.append(t.detach().cpu().contiguous().numpy().tobytes())
    return out


def vector_case(scenario: str, steps: int, scripted: bool, num_worlds: int = 16, **config: object) -> str:
    """Hash of a ``vector_env`` rollout."""
    env = mazone.vector_env(scenario, num_worlds=num_worlds, final_observation=False, **config)
    obs = env.reset(seed=3)
    h = hashlib.sha256()
    gen = torch.Generator().manual_seed(5)
    for _ in range(steps):
        if scripted:
            act = env.scripted_actions()
        elif env.num_actions:
            act = torch.randint(0, env.num_actions, (env.num_envs,), generator=gen)
        else:
            act = torch.rand(env.num_envs, env.action_dim, generator=gen) * 2 - 1
        obs, rew, term, trunc, info = env.step(act)
        for t in (obs, rew, term, trunc):
            if isinstance(t, dict):
                for v in t.values():
                    h.update(v.detach().cpu().numpy().tobytes())
            else:
                h.update(t.detach().cpu().numpy().tobytes())
        for b in _state_bytes(env):
            h.update(b)
    h.update(json.dumps({k: float(v) for k, v in env.world.stats.items()}, sort_keys=True).encode())
    return h.hexdigest()


def pettingzoo_case(module: str, cycles: int, **config: object) -> str:
    """Hash of a PettingZoo parallel env's episodes (observations, rewards, terms, events)."""
    import importlib

    mod = importlib.import_module(f"mazone.envs.{module}")
    env = mod.parallel_env(**config)
    h = hashlib.sha256()
    obs, infos = env.reset(seed=7)
    rng = np.random.default_rng(11)
    for _ in range(cycles):
        if not env.agents:
            obs, infos = env.reset(seed=int(rng.integers(1 << 30)))
            continue
        acts = {}
        for a in env.agents:
            sp = env.action_space(a)
            if hasattr(sp, "n"):
                acts[a] = int(rng.integers(sp.n))
            else:
                acts[a] = rng.uniform(sp.low, sp.high).astype(np.float32)
        obs, rew, term, trunc, infos = env.step(acts)
        for a in sorted(obs):
            h.update(a.encode())
            h.update(np.asarray(obs[a]).tobytes())
            h.update(np.float64(rew[a]).tobytes())
            h.update(bytes([bool(term[a]), bool(trunc[a])]))
            h.update(str(infos[a].get("event")).encode())
            h.update(json.dumps(infos[a].get("reward_terms", {}), sort_keys=True).encode())
    return h.hexdigest()


def cases() -> dict[str, tuple]:
    scen = ("intersection", "roundabout", "highway", "merge")
    out: dict[str, tuple] = {}
    for s in scen:
        out[f"{s}/random"] = (vector_case, (s, 120, False))
        out[f"{s}/scripted"] = (vector_case, (s, 120, True))
        out[f"{s}/respawn_dense"] = (vector_case, (s, 80, False), {"num_learned": 8, "traffic_density": 0.3})
        out[f"{s}/pettingzoo"] = (pettingzoo_case, (f"{s}_v0", 150))
    out["intersection/right_hand"] = (vector_case, ("intersection", 120, False), {"right_of_way": "right_hand"})
    out["intersection/no_learned"] = (vector_case, ("intersection", 150, False), {"num_learned": 0})
    for act in ("steer_gas_brake", "discrete5", "discrete36"):
        out[f"intersection/{act}"] = (vector_case, ("intersection", 80, False), {"action_type": act})
    for act in ("meta", "acc", "maneuver"):
        out[f"highway/{act}"] = (vector_case, ("highway", 80, False), {"action_type": act})
    out["highway/highway_paper"] = (
        vector_case,
        ("highway", 80, False),
        {"observation": "highway_paper", "action_type": "maneuver", "reward": "maneuver_paper"},
    )
    out["intersection/carintersect"] = (
        vector_case,
        ("intersection", 80, False),
        {"observation": "carintersect", "reward": "carintersect", "right_of_way": "right_hand"},
    )
    out["intersection/carla"] = (
        vector_case,
        ("intersection", 80, False),
        {"action_type": "discrete36", "reward": "carla_exp5"},
    )
    out["intersection/bev"] = (vector_case, ("intersection", 40, False, 4), {"observation": "vector+bev"})
    if os.environ.get("GOLDEN_COMPILE", "1") == "1":
        out["intersection/compiled"] = (vector_case, ("intersection", 60, False), {"compile": True})
        out["highway/compiled"] = (vector_case, ("highway", 60, False), {"compile": True})
    return out


def run(only: str | None) -> dict[str, str]:
    torch.set_num_threads(1)
    res = {}
    for name, spec in cases().items():
        if only and only not in name:
            continue
        fn, args = spec[0], spec[1]
        kw = spec[2] if len(spec) > 2 else {}
        try:
            res[name] = fn(*args, **kw)
        except Exception as exc:  # a case that raises is a difference too
            res[name] = f"error: {type(exc).__name__}: {exc}"
        print(f"{name}: {res[name][:16]}", flush=True)
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--write", metavar="FILE")
    g.add_argument("--check", metavar="FILE")
    ap.add_argument("--only", help="run the cases whose name contains this")
    args = ap.parse_args()
    res = run(args.only)
    if args.write:
        with open(args.write, "w") as f:
            json.dump(res, f, indent=1, sort_keys=True)
        return 0
    with open(args.check) as f:
        ref = json.load(f)
    bad = [k for k in res if ref.get(k) != res[k]]
    for k in bad:
        print(f"DIFFERENT: {k}", file=sys.stderr)
    print(f"{len(res) - len(bad)} same, {len(bad)} different")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
