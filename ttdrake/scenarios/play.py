"""Serve + I-, V- and X-play: rallies that open with a backhand serve and go on with drives.

Each rally opens with the opponent's backhand serve (``serve.ServeLaunch``); the balls after it
are the opponent's topspin drives, struck behind their end line without a bounce on their own
half, over the net and once onto the robot's half. Episode i is a serve when
``i % serve_every == 0`` (``serve_every = 0``: no serves), a drive otherwise.

Drives (frame T, SI units; uniform, independent; *choose*, the paper gives no distributions):
struck from behind the opponent's end line a little above the table, v_x towards the robot,
rising a little over the net, with topspin (w_y < 0 for a ball moving towards -x_T) and some side
spin. Each drive is aimed at a placement on the robot's half: its v_y is set so that the straight
line from the launch point reaches y_T = placement at x_T = ``aim_x``, where the placement is the
episode's placement centre (cycled by episode index) plus a uniform offset. Drag, Magnus and the
bounce then decide where it really goes; illegal balls are redrawn.

The three patterns (paper, real-robot scenarios):
- I-play: every drive to the middle (placement centre 0); goal [2.4, 0].
- V-play: drives alternate between the robot's left and right (placement centres +0.35 / -0.35 m
  by episode index parity), the robot returns everything to the middle: the two paths form a V;
  goal [2.4, 0].
- X-play: drives alternate left/right as in V-play and the goals alternate [2.2, -0.3] /
  [2.2, 0.3] by episode index, so a ball placed on the robot's left is returned to its right and
  vice versa: both diagonals are played, an X.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from ttdrake.scenarios.base import cycled_goals
from ttdrake.scenarios.launch import (
    Interval,
    LaunchScenario,
    check_interval,
    check_point,
    span,
    uniform,
)
from ttdrake.scenarios.legality import HitWindow
from ttdrake.scenarios.serve import ServeLaunch


@dataclass
class DriveLaunch:
    """Uniform launch intervals of the opponent's topspin drive (frame T)."""

    x: Interval = span(2.90, 3.30)  # m, contact point behind the opponent's end line (2.74)
    y: Interval = span(-0.30, 0.30)  # m, where the opponent stands across the table
    z: Interval = span(0.15, 0.40)  # m, above the table surface
    v_x: Interval = span(-7.0, -4.5)  # m/s, towards the robot
    v_z: Interval = span(1.0, 2.8)  # m/s, rising over the net (topspin brings it down)
    placement: Interval = span(-0.15, 0.15)  # m, offset of the aim around the placement centre
    w_x: Interval = span(-15.0, 15.0)  # rad/s, corkscrew spin (about x_T)
    w_y: Interval = span(-90.0, -20.0)  # rad/s, topspin (about y_T; < 0 is topspin here)
    w_z: Interval = span(-40.0, 40.0)  # rad/s, side spin (about z_T)
    aim_x: float = 0.6  # m, x_T at which the straight aiming line reaches the placement

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name != "aim_x":
                value = check_interval(f"DriveLaunch.{f.name}", getattr(self, f.name))
                setattr(self, f.name, value)

    def draw(self, rng: np.random.Generator, centre_y: np.ndarray) -> np.ndarray:
        """Launch states (n, 9) aimed at placements around ``centre_y`` (n,) (m, y_T)."""
        n = centre_y.size
        x, y, z = (uniform(rng, getattr(self, k), n) for k in ("x", "y", "z"))
        v_x, v_z = uniform(rng, self.v_x, n), uniform(rng, self.v_z, n)
        target = centre_y + uniform(rng, self.placement, n)
        v_y = (target - y) / (x - self.aim_x) * (-v_x)
        w = [uniform(rng, getattr(self, k), n) for k in ("w_x", "w_y", "w_z")]
        return np.stack([x, y, z, v_x, v_y, v_z, *w], axis=1)


@dataclass
class PlayConfig:
    """A rally pattern's balls: serve, then drives placed by a cycle of centres; goals by a
    cycle (the world's physics is not part of it)."""

    serve: ServeLaunch = field(default_factory=ServeLaunch)  # the opening serve
    drive: DriveLaunch = field(default_factory=DriveLaunch)  # the drives after it
    serve_every: int = 3  # episode i is a serve when i % serve_every == 0 (0: never)
    # m, y_T of the drives' aim, cycled by episode
    placement_centres: list[float] = field(default_factory=lambda: [0.0])
    # m, (x_T, y_T) landing points cycled by episode
    goals: list[list[float]] = field(default_factory=lambda: [[2.4, 0.0]])
    window: HitWindow = field(default_factory=HitWindow)  # hittable region on the hitting plane

    def __post_init__(self) -> None:
        if self.serve_every < 0:
            raise ValueError(f"PlayConfig.serve_every must be >= 0, got {self.serve_every}")
        if len(self.placement_centres) == 0 or len(self.goals) == 0:
            raise ValueError("PlayConfig needs at least one of placement_centres and of goals")
        self.placement_centres = check_point(
            "PlayConfig.placement_centres", self.placement_centres, len(self.placement_centres)
        )
        self.goals = [check_point(f"PlayConfig.goals[{i}]", g, 2) for i, g in enumerate(self.goals)]

    def goal_at(self, episode: np.ndarray) -> np.ndarray:
        """The goals (M, 2) of the episode indices (M,): ``goals`` cycled."""
        return cycled_goals(self.goals, episode)


def i_play_config() -> PlayConfig:
    """Serve + I-play: drives to the middle, goal [2.4, 0]."""
    return PlayConfig()


def v_play_config() -> PlayConfig:
    """Serve + V-play: drives alternate left / right (+0.35 / -0.35 m), goal [2.4, 0]."""
    return PlayConfig(placement_centres=[0.35, -0.35])


def x_play_config() -> PlayConfig:
    """Serve + X-play: drives alternate left / right, goals alternate right / left (crossed)."""
    return PlayConfig(placement_centres=[0.35, -0.35], goals=[[2.2, -0.3], [2.2, 0.3]])


class ServeAndPlay(LaunchScenario):
    """Rallies: a backhand serve every ``serve_every`` episodes, drives in between."""

    config_type = PlayConfig
    default_name = "serve_i_play"

    def is_serve(self, episode: np.ndarray) -> np.ndarray:
        """True for the episodes (indices) that open a rally with a serve."""
        episode = np.asarray(episode, dtype=np.int64)
        if self.config.serve_every == 0:
            return np.zeros(episode.shape, dtype=bool)
        return episode % self.config.serve_every == 0

    def placement_centre(self, episode: np.ndarray) -> np.ndarray:
        """The drives' placement centre y_T (m) for the episode indices."""
        centres = np.asarray(self.config.placement_centres, dtype=float)
        return centres[np.asarray(episode, dtype=np.int64) % centres.size]

    def draw_launch(
        self, rng: np.random.Generator, episode: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        serve = self.is_serve(episode)
        states = np.empty((episode.size, 9))
        states[serve] = self.config.serve.draw(rng, int(serve.sum()))
        states[~serve] = self.config.drive.draw(rng, self.placement_centre(episode[~serve]))
        return states, serve.astype(np.int64)
