"""Shared machinery of the simulated scenarios: launch draws, flight, rejection and redraw.

A simulated scenario draws launch states (frame T, SI units) for a batch of episode indices,
flies them through the physics to the hitting plane (``legality.fly_to_hitting_plane``) and
redraws the rejected ones for the same episode indices until every index has a legal ball. All
randomness comes from the generator passed to ``sample``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import field
from typing import Any

import numpy as np

from ttdrake.physics.config import PhysicsConfig
from ttdrake.scenarios.base import IncomingBalls
from ttdrake.scenarios.legality import HitWindow, fly_to_hitting_plane

# A [low, high] interval for a uniform draw; low == high gives a constant. A list, not a tuple,
# so that the configs holding intervals load from YAML (``ttdrake.config.loader``).
Interval = list[float]


def span(low: float, high: float) -> Any:
    """A dataclass field defaulting to the interval [low, high]."""
    return field(default_factory=lambda: [float(low), float(high)])


def check_interval(name: str, value: Any) -> Interval:
    """``value`` as a finite [low, high] list with low <= high; ValueError otherwise."""
    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a (low, high) pair, got {value!r}") from exc
    if not (np.isfinite(low) and np.isfinite(high) and low <= high):
        raise ValueError(f"{name} must be finite with low <= high, got {value!r}")
    return [low, high]


def check_point(name: str, value: Any, n: int) -> list[float]:
    """``value`` as ``n`` finite floats (a goal, a head position); ValueError otherwise."""
    try:
        point = [float(v) for v in value]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be {n} numbers, got {value!r}") from exc
    if len(point) != n or not np.all(np.isfinite(point)):
        raise ValueError(f"{name} must be {n} finite numbers, got {value!r}")
    return point


def uniform(rng: np.random.Generator, interval: Interval, n: int) -> np.ndarray:
    """n uniform draws from the closed interval (low, high)."""
    low, high = interval
    return rng.uniform(low, high, n) if high > low else np.full(n, float(low))


class LaunchScenario(ABC):
    """Base of the simulated scenarios: subclasses say how to launch and where the goal is.

    ``config`` is the scenario's distribution (a ``config_type`` with a ``window``; None: its
    default), ``name`` its scenario name (None: ``default_name``), ``physics`` the world's flight
    and bounce model (None: ``PhysicsConfig()``, the paper's bounces): the physics belongs to the
    world, not to the distribution.
    """

    max_rounds: int = 50  # redraw rounds before giving up (an acceptance rate near zero)
    config_type: type  # the distribution's config dataclass
    default_name: str  # the scenario name when none is given

    def __init__(
        self, config: Any = None, name: str | None = None, physics: PhysicsConfig | None = None
    ) -> None:
        self.config = config if config is not None else self.config_type()
        self.name = name if name is not None else self.default_name
        self.physics = physics if physics is not None else PhysicsConfig()
        self.window: HitWindow = self.config.window

    @abstractmethod
    def draw_launch(
        self, rng: np.random.Generator, episode: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Launch states (M, 9) for the episode indices (M,) and the bounces each must make on
        the opponent's half before the net (M,) (1 for a serve, 0 for a rally ball)."""

    def goal(self, episode: np.ndarray) -> np.ndarray:
        """The desired landing points (M, 2) (x_T, y_T in m) for the episode indices (M,)."""
        return self.config.goal_at(episode)

    def sample(self, rng: np.random.Generator, n: int, start_index: int = 0) -> IncomingBalls:
        """``n`` legal incoming balls for episodes start_index .. start_index + n - 1."""
        if n < 0:
            raise ValueError(f"n must be >= 0, got {n}")
        episodes = np.arange(start_index, start_index + n, dtype=np.int64)
        hit_state = np.full((n, 9), np.nan)
        hit_time = np.full(n, np.nan)
        launch = np.full((n, 9), np.nan)
        pending = np.arange(n)
        drawn = accepted = 0
        for _ in range(self.max_rounds):
            if pending.size == 0:
                break
            # Several candidates per pending episode, sized by the acceptance seen so far; the
            # first legal candidate of each episode is kept (deterministic under the seed).
            rate = (accepted + 1.0) / (drawn + 3.0)
            reps = int(min(64, max(1, np.ceil(1.5 / rate))))
            slots = np.repeat(pending, reps)
            states, bounces = self.draw_launch(rng, episodes[slots])
            arrival = fly_to_hitting_plane(states, bounces, self.physics, self.window)
            drawn += slots.size
            accepted += int(arrival.legal.sum())
            legal = arrival.legal.reshape(pending.size, reps)
            found = legal.any(axis=1)
            pick = np.flatnonzero(found) * reps + legal[found].argmax(axis=1)
            rows = pending[found]
            hit_state[rows] = arrival.hit_state[pick]
            hit_time[rows] = arrival.hit_time[pick]
            launch[rows] = states[pick]
            pending = pending[~found]
        if pending.size:
            raise RuntimeError(
                f"scenario {self.name!r}: {pending.size} of {n} balls still illegal after "
                f"{self.max_rounds} redraw rounds ({drawn} launches drawn); the launch "
                "distribution rarely produces a legal ball with this physics and hit window"
            )
        return IncomingBalls(
            hit_state=hit_state, hit_time=hit_time, goal=self.goal(episodes), launch=launch
        )

    def acceptance_rate(self, rng: np.random.Generator, n: int = 1000) -> float:
        """Fraction of n launch draws that are legal (a diagnostic for the distributions)."""
        states, bounces = self.draw_launch(rng, np.arange(n, dtype=np.int64))
        return float(fly_to_hitting_plane(states, bounces, self.physics, self.window).legal.mean())
