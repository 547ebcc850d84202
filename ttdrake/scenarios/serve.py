"""The backhand serve: the opponent serves from behind their end line; two bounces, one per half.

Launch distribution (frame T, SI units, all uniform and independent; *choose*, the paper gives
none): a right-handed opponent's backhand serve, struck just behind the opponent's end line
(x_T = 2.74 m) from the middle to their backhand side (their left is -y_T), a little above the
table; the ball goes down onto the server's own half, over the net and bounces once on the
robot's half (ITTF serve rule). Spin is the serve's mix of side spin (about z_T), back/top spin
(about y_T; for a ball moving towards -x_T, w_y < 0 is topspin) and a little corkscrew (about
x_T). Launches that do not give a legal ball (``legality``) are redrawn.

It is one serve repeated with a player's variation (speed about +-14 %, placement, spin), not any
serve; even so a fixed action scatters its landing points by about 0.3 m with the paper's
bounces (``benchmarks/results/system_noise.json``). With the realistic bounce model the table's
friction takes speed off at each bounce, and only the fastest of these serves (launch v_x from
about -5.3 to -6.0 m/s) reach the hitting plane without a second bounce on the robot's half:
about 5 % of the draws are legal there, so sampling is slower but the distribution the same.

Goal: [2.0, 0] (paper, backhand serve scenario).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from ttdrake.scenarios.base import OneGoal
from ttdrake.scenarios.launch import (
    Interval,
    LaunchScenario,
    check_interval,
    check_point,
    span,
    uniform,
)
from ttdrake.scenarios.legality import HitWindow


@dataclass
class ServeLaunch:
    """Uniform launch intervals of a backhand serve (frame T)."""

    x: Interval = span(2.78, 2.95)  # m, contact point behind the opponent's end line (2.74)
    y: Interval = span(-0.30, 0.00)  # m, middle to the server's backhand side (-y_T)
    z: Interval = span(0.08, 0.28)  # m, above the table surface
    v_x: Interval = span(-6.0, -4.5)  # m/s, towards the robot
    v_y: Interval = span(-0.5, 0.5)  # m/s, across the table
    v_z: Interval = span(-2.0, -0.8)  # m/s, down onto the server's half
    w_x: Interval = span(-10.0, 10.0)  # rad/s, corkscrew spin (about x_T)
    w_y: Interval = span(-30.0, 30.0)  # rad/s, back (+) / top (-) spin (about y_T)
    w_z: Interval = span(-40.0, 40.0)  # rad/s, side spin (about z_T)

    def __post_init__(self) -> None:
        for f in fields(self):
            setattr(self, f.name, check_interval(f"ServeLaunch.{f.name}", getattr(self, f.name)))

    def draw(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n launch states (n, 9): p_TB, v_TB, w_B."""
        return np.stack([uniform(rng, getattr(self, f.name), n) for f in fields(self)], axis=1)


@dataclass
class ServeConfig(OneGoal):
    """The backhand-serve scenario's balls (the world's physics is not part of it)."""

    launch: ServeLaunch = field(default_factory=ServeLaunch)  # launch distribution
    goal: list[float] = field(default_factory=lambda: [2.0, 0.0])  # m, landing point (x_T, y_T)
    window: HitWindow = field(default_factory=HitWindow)  # hittable region on the hitting plane

    def __post_init__(self) -> None:
        self.goal = check_point("ServeConfig.goal", self.goal, 2)


class BackhandServe(LaunchScenario):
    """Incoming balls from the opponent's backhand serve (two bounces: server's half, robot's)."""

    config_type = ServeConfig
    default_name = "serve"

    def draw_launch(
        self, rng: np.random.Generator, episode: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        return self.config.launch.draw(rng, episode.size), np.ones(episode.size, np.int64)
