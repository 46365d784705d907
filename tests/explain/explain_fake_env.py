"""A tiny engine with the VectorEnv interface (docs/engine_api.md) and toy policies, for tests.

Observations are fresh uniform draws in [-1, 1] each step (neighbour slots empty with probability
0.3: features 0, presence -1, id -1); each row's car finishes with probability 0.05 per step.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

K = 2
NAMES = (
    "ego_speed",
    "ego_accel",
    "ego_lateral",
    "ego_speed_limit",
    *[f"neighbor_{k}_{f}" for k in range(K) for f in ("presence", "x", "vx")],
)
LAYOUT = {"ego": slice(0, 4), "neighbor_0": slice(4, 7), "neighbor_1": slice(7, 10)}
LOW = np.array([0.0, -8.0, -4.0, 0.0] + [0.0, -50.0, -20.0] * K, dtype=np.float32)
HIGH = np.array([40.0, 8.0, 4.0, 40.0] + [1.0, 50.0, 20.0] * K, dtype=np.float32)


class FakeVectorEnv:
    def __init__(self, num_worlds=8, num_learned=2, discrete=False, seed=0, with_raw=False):
        if with_raw:
            self.raw_observation = self._raw_observation
        self.num_worlds, self.num_learned = num_worlds, num_learned
        self.num_envs = num_worlds * num_learned
        self.feature_names = NAMES
        self.observation_layout = dict(LAYOUT)
        self.obs_dim = len(NAMES)
        self.feature_low, self.feature_high = LOW, HIGH
        self.action_type = "discrete" if discrete else "continuous"
        self.action_dim = 1 if discrete else 2
        self.num_actions = 3 if discrete else None
        self.action_names = ("SLOWER", "IDLE", "FASTER") if discrete else None
        self.gen = torch.Generator().manual_seed(seed)
        self.next_id = 0
        self.steps_taken = 0
        self._draw()

    def _draw(self):
        n = self.num_envs
        obs = torch.rand(n, self.obs_dim, generator=self.gen) * 2 - 1
        present = torch.rand(n, K, generator=self.gen) > 0.3
        ids = torch.randint(0, 1000, (n, K), generator=self.gen)
        for k in range(K):
            sl = LAYOUT[f"neighbor_{k}"]
            obs[:, sl] = torch.where(present[:, k : k + 1], obs[:, sl], 0.0)
            obs[:, sl.start] = torch.where(present[:, k], 1.0, -1.0)
        self._obs, self._ids = obs, torch.where(present, ids, -1)
        low, high = torch.from_numpy(LOW), torch.from_numpy(HIGH)
        self._raw = low + (obs + 1) / 2 * (high - low)  # measured before any wrapper bug

    def _raw_observation(self):
        return self._raw.clone()

    def reset(self, seed=None):
        if seed is not None:
            self.gen.manual_seed(seed)
        self._draw()
        return self._obs.clone()

    def observation(self):
        return self._obs.clone()

    def neighbor_ids(self):
        return self._ids.clone()

    def step(self, actions):
        assert actions.shape[0] == self.num_envs
        self.steps_taken += 1
        done = torch.rand(self.num_envs, generator=self.gen) < 0.05
        self._draw()
        mask = None
        if self.num_actions:
            mask = torch.ones(self.num_envs, self.num_actions, dtype=torch.bool)
            mask[::3, 2] = False
        info = {"action_mask": mask, "final_observation": self._obs.clone()}
        return self._obs.clone(), torch.zeros(self.num_envs), done, torch.zeros_like(done), info

    def baseline_observation(self, name):
        assert name == "empty_road"
        base = torch.zeros(self.obs_dim)
        base[0] = base[3] = 0.5  # speed at the limit
        for k in range(K):
            base[LAYOUT[f"neighbor_{k}"].start] = -1.0
        return base


class ToyActor(nn.Module):
    """A seeded tanh MLP; ``blocked`` inputs are multiplied by 0 (the paper's broken concat)."""

    def __init__(self, num_out, blocked=(), seed=0, tanh_out=True):
        super().__init__()
        torch.manual_seed(seed)
        self.net = nn.Sequential(nn.Linear(len(NAMES), 32), nn.Tanh(), nn.Linear(32, num_out))
        gate = torch.ones(len(NAMES))
        gate[list(blocked)] = 0.0
        self.register_buffer("gate", gate)
        self.tanh_out = tanh_out

    def forward(self, obs):
        out = self.net(obs * self.gate)
        return torch.tanh(out) if self.tanh_out else out


class ToyPolicy:
    def __init__(self, discrete=False, blocked=(), seed=0):
        self.action_type = "discrete" if discrete else "continuous"
        self.actor = ToyActor(3 if discrete else 2, blocked, seed, tanh_out=not discrete)
        self.calls = 0

    def act(self, obs, deterministic=True, action_mask=None):
        self.calls += 1
        with torch.no_grad():
            out = self.actor(obs)
        if self.action_type == "continuous":
            return out
        if action_mask is not None:
            out = out.masked_fill(~action_mask, float("-inf"))
        return out.argmax(-1)


class MisnormalizingEnv(FakeVectorEnv):
    """Wrapper bug: feature ``index`` is shifted by -1 (the paper's (-2, 0) instead of (-1, 1)),
    optionally clipped back into [-1, 1] as the engine clips observations."""

    def __init__(self, index, clip, **kwargs):
        self.index, self.clip = index, clip
        super().__init__(**kwargs)

    def _draw(self):
        super()._draw()
        v = self._obs[:, self.index] - 1.0
        self._obs[:, self.index] = v.clamp(-1, 1) if self.clip else v
