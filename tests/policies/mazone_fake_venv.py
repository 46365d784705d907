"""A tiny engine with the ``mazone.vector.VectorEnv`` interface (docs/engine_api.md), for tests.

Each row is a point that must reach a goal in the unit square: arrival (+1), leaving the square
(off-road), or timeout after ``max_steps``. Fully batched and seeded; state_dict round-trips.
"""

from __future__ import annotations

from types import SimpleNamespace

import torch

EVENTS = ("none", "collision", "off_road", "arrived", "timeout")
MOVES = torch.tensor([[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])


class FakeVectorEnv:
    def __init__(self, num_worlds=4, num_learned=2, max_steps=20, discrete=False, seed=None):
        self.num_worlds, self.num_learned = num_worlds, num_learned
        self.num_envs = num_worlds * num_learned
        self.device = torch.device("cpu")
        self.config = SimpleNamespace(max_steps=max_steps)
        self.max_steps, self.dt = max_steps, 0.1
        self.action_type = "discrete5" if discrete else "continuous"
        self.action_dim = 1 if discrete else 2
        self.num_actions = 5 if discrete else None
        self.feature_names = tuple(f"f{i}" for i in range(10))
        self.observation_layout = {
            "ego": slice(0, 3),
            "neighbor_0": slice(3, 5),
            "neighbor_1": slice(5, 7),
            "route": slice(7, 9),
            "clock": slice(9, 10),
        }
        self.obs_dim, self.critic_obs_dim = 10, 12
        self.reward_weights = {"progress": 1.0, "arrival": 1.0}
        self.gen = torch.Generator().manual_seed(0 if seed is None else seed)
        self.pos = torch.zeros(self.num_envs, 2)
        self.goal = torch.zeros(self.num_envs, 2)
        self.steps = torch.zeros(self.num_envs, dtype=torch.long)
        self.step_calls = []

    def reset(self, seed=None):
        if seed is not None:
            self.gen.manual_seed(seed)
        self._respawn(torch.ones(self.num_envs, dtype=torch.bool))
        return self.observation()

    def _respawn(self, rows):
        n = int(rows.sum())
        self.pos[rows] = torch.rand(n, 2, generator=self.gen) * 0.6 + 0.2
        self.goal[rows] = torch.rand(n, 2, generator=self.gen) * 0.6 + 0.2
        self.steps[rows] = 0

    def observation(self):
        delta = self.goal - self.pos
        other = self.pos.roll(1, 0)
        return torch.cat(
            [
                self.pos * 2 - 1,
                (self.steps.float() / self.max_steps)[:, None] * 2 - 1,
                (other - self.pos).clamp(-1, 1),
                (other.roll(1, 0) - self.pos).clamp(-1, 1),
                delta.clamp(-1, 1),
                torch.zeros(self.num_envs, 1),
            ],
            dim=1,
        )

    def critic_observation(self):
        return torch.cat([self.observation(), self.goal * 2 - 1], dim=1)

    def action_mask(self):
        if self.num_actions is None:
            return None
        nxt = self.pos[:, None, :] + 0.1 * MOVES[None]
        return ((nxt > 0) & (nxt < 1)).all(-1)

    def scripted_actions(self):
        delta = (self.goal - self.pos).clamp(-1, 1)
        if self.num_actions is None:
            return delta
        return (delta[:, None, :] * MOVES[None]).sum(-1).argmax(-1)

    def step(self, actions):
        self.step_calls.append(actions.clone())
        if self.num_actions is None:
            move = actions.clamp(-1, 1) * 0.1
        else:
            move = MOVES[actions.long()] * 0.1
        before = (self.goal - self.pos).norm(dim=-1)
        self.pos = self.pos + move
        self.steps += 1
        after = (self.goal - self.pos).norm(dim=-1)
        arrived = after < 0.08
        off = ((self.pos < 0) | (self.pos > 1)).any(-1) & ~arrived
        terminated = arrived | off
        truncated = (self.steps >= self.max_steps) & ~terminated
        event = torch.zeros(self.num_envs, dtype=torch.long)
        event[off] = EVENTS.index("off_road")
        event[arrived] = EVENTS.index("arrived")
        event[truncated] = EVENTS.index("timeout")
        terms = {"progress": (before - after) * 10, "arrival": arrived.float()}
        reward = terms["progress"] + terms["arrival"] - off.float()
        final = self.observation()
        length = self.steps.clone()
        speed = move.norm(dim=-1) / self.dt
        done = terminated | truncated
        self._respawn(done)
        info = {
            "reward_terms": terms,
            "event": event,
            "final_observation": final,
            "critic_obs": self.critic_observation(),
            "speed": speed,
            "episode_length": length,
            "action_mask": self.action_mask(),
        }
        return self.observation(), reward, terminated, truncated, info

    def state_dict(self):
        return {
            "pos": self.pos.clone(),
            "goal": self.goal.clone(),
            "steps": self.steps.clone(),
            "gen": self.gen.get_state(),
        }

    def load_state_dict(self, state):
        self.pos = state["pos"].clone()
        self.goal = state["goal"].clone()
        self.steps = state["steps"].clone()
        self.gen.set_state(state["gen"])
