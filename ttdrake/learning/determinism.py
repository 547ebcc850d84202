"""What makes a learning run a function of its seed alone: per-episode generators, one thread.

- ``EpisodeGenerators``: numpy generators seeded by (seed, episode, stream). An episode's draws
  then depend on the seed and the episode, not on how many numbers earlier episodes drew, and a
  checkpoint restores the current ones exactly (``state_dict``).
- ``one_torch_thread``: run a function with torch on one intra-op thread. MKL's matrix products
  are not bitwise reproducible across thread counts (on this project's machine a 5-row
  ``torch.baddbmm`` already rounds differently on 1 and 2 threads), so the same seed would give
  different runs under different ``torch.set_num_threads``. The APRG nets are far too small to
  gain from threads.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import ParamSpec, TypeVar

import numpy as np
import torch

P = ParamSpec("P")
R = TypeVar("R")


def one_torch_thread(function: Callable[P, R]) -> Callable[P, R]:
    """``function`` run with ``torch.set_num_threads(1)``, the caller's count restored after:
    its results are the same bits whatever thread count the process uses."""

    @functools.wraps(function)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        threads = torch.get_num_threads()
        if threads == 1:
            return function(*args, **kwargs)
        torch.set_num_threads(1)
        try:
            return function(*args, **kwargs)
        finally:
            torch.set_num_threads(threads)

    return wrapper


class EpisodeGenerators:
    """Numpy generators seeded by (seed, episode, stream), for the current episode only.

    ``get(episode, stream)`` returns the stream's generator of that episode, created at its
    first use and continued by later calls; moving to another episode drops the old ones.
    """

    def __init__(self, seed: int) -> None:
        self.seed = int(seed)
        self._episode = 0
        self._streams: dict[int, np.random.Generator] = {}

    def get(self, episode: int, stream: int) -> np.random.Generator:
        if episode != self._episode:
            self._streams = {}
            self._episode = int(episode)
        if stream not in self._streams:
            self._streams[stream] = np.random.default_rng((self.seed, int(episode), int(stream)))
        return self._streams[stream]

    def state_dict(self) -> dict:
        """The seed, the episode and each used stream's bit-generator state."""
        return {
            "seed": self.seed,
            "episode": self._episode,
            "streams": {k: g.bit_generator.state for k, g in self._streams.items()},
        }

    def load_state_dict(self, state: dict) -> None:
        if int(state["seed"]) != self.seed:
            raise ValueError(f"generator state of seed {state['seed']}, not {self.seed}")
        self._episode = int(state["episode"])
        self._streams = {}
        for stream, bit_state in state["streams"].items():
            g = np.random.default_rng()
            g.bit_generator.state = bit_state
            self._streams[int(stream)] = g
