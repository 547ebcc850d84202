"""The scenario interface: where incoming balls come from and where the robot should return them.

A scenario draws incoming balls from a launch (an opponent's serve or stroke, a ball machine),
flies them through the physics (drag, Magnus, table bounces) to the hitting plane
x_T = HIT_PLANE_X, and pairs each with a goal on the opponent's half. Everything is in the table
frame T, SI units; every draw comes from the generator passed in.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class IncomingBalls:
    """N incoming balls at the hitting plane, with their goals."""

    hit_state: np.ndarray  # (N, 9) p_TB, v_TB, w_B when the centre crosses x_T = HIT_PLANE_X
    hit_time: np.ndarray  # (N,) s from the launch to the hitting plane
    goal: np.ndarray  # (N, 2) desired landing point (x_T, y_T), m
    launch: np.ndarray  # (N, 9) the launch state the ball was flown from (NaN for recorded balls)
    # (N, 9) a state the ball is flown from to its hitting state in ``hit_time`` (None: the
    # launch); a recorded ball's is its recorded state just after the opponent's hit
    start: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.hit_state.shape[0])

    @property
    def start_state(self) -> np.ndarray:
        """(N, 9) where to put each ball into a simulation so that it arrives at its hitting
        state ``hit_time`` later: the launch, or for a recorded ball its recorded state."""
        return self.launch if self.start is None else self.start


def cycled_goals(goals: Sequence[Sequence[float]], episode: np.ndarray) -> np.ndarray:
    """The goals (M, 2) of the episode indices (M,) from a cycle of landing points (K, 2) (m,
    x_T y_T): episode i gets goal i % K. Every scenario config's ``goal_at`` is this."""
    cycle = np.asarray(goals, dtype=float).reshape(-1, 2)
    return cycle[np.asarray(episode, dtype=np.int64) % cycle.shape[0]]


class OneGoal:
    """Mixin of a scenario config whose every ball has the one goal in its ``goal`` field."""

    goal: list[float]  # m, the landing point (x_T, y_T)

    def goal_at(self, episode: np.ndarray) -> np.ndarray:
        """The goals (M, 2) of the episode indices (M,): the one goal."""
        return cycled_goals([self.goal], episode)


class Scenario(Protocol):
    """An incoming-ball generator."""

    name: str

    def sample(self, rng: np.random.Generator, n: int, start_index: int = 0) -> IncomingBalls:
        """Draw ``n`` incoming balls for episodes start_index .. start_index + n - 1.

        The episode index matters for scenarios that alternate (V-play placement, X-play goals).
        Only balls that reach the hitting plane after a legal bounce on the robot's half are
        returned: a scenario redraws the others, so exactly ``n`` come back.
        """
        ...
