"""Per-iteration training statistics: episode returns and the adapter's logged outcomes."""

from __future__ import annotations

import math

import torch


class EpisodeStats:
    """Per-iteration statistics from the adapter's ``extras["log"]`` and the rewards.

    Episode returns are accumulated per row ``[num_envs]`` (in place: rollouts run under
    inference mode); the returns of episodes that end during an iteration are averaged.
    """

    def __init__(self, num_envs: int, device: str | torch.device) -> None:
        self.returns = torch.zeros(num_envs, device=device)
        self._finished: list[torch.Tensor] = []
        self._logs: dict[str, list[torch.Tensor]] = {}

    def step(self, rewards: torch.Tensor, dones: torch.Tensor, extras: dict) -> None:
        self.returns += rewards
        self._finished.append(self.returns[dones])
        self.returns.masked_fill_(dones, 0.0)
        for key, value in extras["log"].items():
            self._logs.setdefault(key, []).append(value.reshape(-1))

    def summary(self) -> dict[str, float]:
        """Means over the iteration (NaN where nothing was observed); then clears the buffers."""
        finished = torch.cat(self._finished) if self._finished else torch.zeros(0)
        out = {"episodes": float(finished.numel()), "mean_return": mean_or_nan(finished)}
        for key, values in self._logs.items():
            out[key] = mean_or_nan(torch.cat(values))
        self._finished.clear()
        self._logs.clear()
        return out

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"returns": self.returns.clone()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.returns.copy_(state["returns"])


def mean_or_nan(values: torch.Tensor) -> float:
    return float(values.float().mean()) if values.numel() else math.nan
