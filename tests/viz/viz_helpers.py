"""Test helpers of the viz tests: a fake mazone PettingZoo env, a fake policy, .rrd reading."""

from collections import defaultdict

import numpy as np
import torch
from rerun.chunk import RrdReader

from mazone.viz.frame import VehicleFrame, road_drawing_from_network


def read_rows(path):
    """entity path -> list of (step or None, record-batch row dict)."""
    rows = defaultdict(list)
    for chunk in RrdReader(path).store().stream():
        rb = chunk.to_record_batch()
        data = rb.to_pydict()
        steps = data.get("step", [None] * rb.num_rows)
        for i in range(rb.num_rows):
            rows[chunk.entity_path].append((steps[i], {k: v[i] for k, v in data.items() if ":" in k}))
    for v in rows.values():
        v.sort(key=lambda r: -1 if r[0] is None else r[0])
    return rows


class FakeParallelEnv:
    """A tiny PettingZoo-style env with the mazone raw-env hooks the viz front-end uses.

    Two learned cars drive east at 10 m/s (dt 0.1 s) next to one scripted car. ``learned_0``
    collides at step 3 and ``learned_2`` enters in its place (new name, new vehicle id); the
    episode truncates after ``max_steps``. Observation: ego (x/100, y/100, speed/20) then two
    neighbor slots of (dx/50, dy/50, present), features in [-1, 1].
    """

    feature_names = ("ego_x", "ego_y", "ego_speed") + tuple(
        f"neighbor_{k}_{q}" for k in range(2) for q in ("dx", "dy", "present")
    )
    observation_layout = {"ego": slice(0, 3), "neighbor_0": slice(3, 6), "neighbor_1": slice(6, 9)}

    def __init__(self, network, max_steps=8, discrete=False, num_learned=2, action_type=None):
        self.network = network
        self.max_steps = max_steps
        self.discrete = discrete
        self.action_names = ("slower", "idle", "faster") if discrete else ("acceleration", "steering")
        self.unwrapped = self
        self._drawing = None

    def close(self):
        pass

    def road_drawing(self):
        if self._drawing is None:
            self._drawing = road_drawing_from_network(self.network)
        return self._drawing

    def reset(self, seed=None):
        self.t = 0
        self.next_agent = 2
        self.next_vid = 100
        # vehicle id -> [x, y, heading, speed, learned]
        self.cars = {
            0: [-60.0, 2.0, 0.0, 10.0, True],
            1: [-40.0, 2.0, 0.0, 10.0, True],
            7: [-20.0, -2.0, np.pi, 8.0, False],
        }
        self.agent_vehicle_ids = {"learned_0": 0, "learned_1": 1}
        self.agents = list(self.agent_vehicle_ids)
        return self._obs(), {a: self._info(a, None) for a in self.agents}

    def vehicle_frame(self):
        ids = np.array(sorted(self.cars), dtype=np.int64)
        c = np.array([self.cars[i] for i in ids], dtype=np.float64).reshape(-1, 5)
        route = {int(v): np.array([[c[k, 0], c[k, 1]], [60.0, c[k, 1]]]) for k, v in enumerate(ids) if c[k, 4]}
        return VehicleFrame(
            id=ids,
            x=c[:, 0].copy(),
            y=c[:, 1].copy(),
            heading=c[:, 2].copy(),
            speed=c[:, 3].copy(),
            length=np.full(len(ids), 5.0),
            width=np.full(len(ids), 2.0),
            learned=c[:, 4].astype(bool),
            route=route,
        )

    def _neighbors(self, vid):
        others = [i for i in sorted(self.cars) if i != vid]
        return (others + [-1, -1])[:2]

    def _obs(self):
        out = {}
        for a in self.agents:
            vid = self.agent_vehicle_ids[a]
            x, y, _, v, _ = self.cars[vid]
            row = [x / 100, y / 100, v / 20]
            for n in self._neighbors(vid):
                if n < 0:
                    row += [0.0, 0.0, -1.0]
                else:
                    row += [(self.cars[n][0] - x) / 50, (self.cars[n][1] - y) / 50, 1.0]
            o = np.clip(np.asarray(row, dtype=np.float32), -1, 1)
            out[a] = {"observation": o, "action_mask": np.array([True, True, False])} if self.discrete else o
        return out

    def _info(self, a, event):
        vid = self.agent_vehicle_ids[a]
        return {
            "vehicle_id": vid,
            "speed": self.cars[vid][3],
            "event": event,
            "neighbor_ids": self._neighbors(vid),
            "reward_terms": {"progress": 0.1, "collision": -1.0 if event == "collision" else 0.0},
        }

    def scripted_actions(self):
        return {a: (1 if self.discrete else np.zeros(2, np.float32)) for a in self.agents}

    def step(self, actions):
        assert set(actions) == set(self.agents)
        self.t += 1
        for car in self.cars.values():
            car[0] += np.cos(car[2]) * car[3] * 0.1
        terms = {a: False for a in self.agents}
        truncs = {a: self.t >= self.max_steps for a in self.agents}
        events = {a: ("timeout" if truncs[a] else None) for a in self.agents}
        if self.t == 3 and "learned_0" in self.agents:
            terms["learned_0"], truncs["learned_0"], events["learned_0"] = True, False, "collision"
        infos = {a: self._info(a, events[a]) for a in self.agents}
        rewards = {a: 0.1 - (1.0 if events[a] == "collision" else 0.0) for a in self.agents}
        obs = self._obs()
        for a in list(self.agents):
            if terms[a] or truncs[a]:
                self.agents.remove(a)
                del self.cars[self.agent_vehicle_ids.pop(a)]
        if self.t == 3 and self.t < self.max_steps:
            name, vid = f"learned_{self.next_agent}", self.next_vid
            self.next_agent += 1
            self.next_vid += 1
            self.cars[vid] = [-70.0, 2.0, 0.0, 9.0, True]
            self.agent_vehicle_ids[name] = vid
            self.agents.append(name)
            new_obs = self._obs()
            obs[name] = new_obs[name]
            infos[name] = self._info(name, None)
        return obs, rewards, terms, truncs, infos


class FakePolicy:
    """Linear policy with the loader's Policy interface (actor, act, action_type, discrete)."""

    is_scripted = False
    checkpoint: dict = {}

    def __init__(self, obs_dim=9, discrete=False, seed=0, n_outputs=None):
        torch.manual_seed(seed)
        self.discrete = discrete
        self.action_type = "meta" if discrete else "continuous"
        self.actor = torch.nn.Sequential(torch.nn.Linear(obs_dim, n_outputs or (3 if discrete else 2)), torch.nn.Tanh())

    def act(self, obs, deterministic=True, env=None):
        if self.is_scripted:
            return {a: env.unwrapped.scripted_actions()[a] for a in obs}
        out = {}
        for a, o in obs.items():
            x = o["observation"] if isinstance(o, dict) else o
            with torch.no_grad():
                y = self.actor(torch.as_tensor(x)[None])[0]
            if self.discrete:
                y = y.masked_fill(~torch.as_tensor(o["action_mask"]).bool(), -1e9)
                out[a] = int(y.argmax())
            else:
                out[a] = y.numpy()
        return out
