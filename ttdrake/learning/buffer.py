"""Replay buffer of one-step episodes (scaled states, goals, normalised actions, targets)."""

from __future__ import annotations

import numpy as np
import torch

FIELDS = {"state": 9, "goal": 2, "action": 3, "params": 3}


class ReplayBuffer:
    """Grows without bound: APRG learns from a few hundred balls, each of which is kept.

    Fields: state (scaled hitting state), goal (metres), action (normalised), params (scaled
    reward parameters). ``tensors()`` returns float32 torch views, cached until the next add.
    """

    def __init__(self) -> None:
        self._data = {k: np.zeros((0, w)) for k, w in FIELDS.items()}
        self._tensors: dict[str, torch.Tensor] | None = None

    def __len__(self) -> int:
        return int(self._data["state"].shape[0])

    def add(self, state, goal, action, params) -> None:
        rows = {"state": state, "goal": goal, "action": action, "params": params}
        n = None
        for k, w in FIELDS.items():
            arr = np.atleast_2d(np.asarray(rows[k], dtype=float))
            if arr.shape[1] != w or (n is not None and arr.shape[0] != n):
                raise ValueError(f"buffer field {k} must be (N, {w}), got {arr.shape}")
            n = arr.shape[0]
            rows[k] = arr
        for k in FIELDS:
            self._data[k] = np.vstack([self._data[k], rows[k]])
        self._tensors = None

    def tensors(self) -> dict[str, torch.Tensor]:
        if self._tensors is None:
            self._tensors = {
                k: torch.as_tensor(v, dtype=torch.float32) for k, v in self._data.items()
            }
        return self._tensors

    def latest(self, name: str, k: int) -> np.ndarray:
        """The last k rows of one field, float64 (a copy)."""
        return self._data[name][len(self) - k :].copy()

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: v.copy() for k, v in self._data.items()}

    def state_dict(self) -> dict[str, np.ndarray]:
        return self.arrays()

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        for k, w in FIELDS.items():
            arr = np.asarray(state[k], dtype=float).reshape(-1, w)
            self._data[k] = arr
        self._tensors = None
