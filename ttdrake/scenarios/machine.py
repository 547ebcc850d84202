"""Ball machine: a fixed spot, or oscillating across the robot's half.

The machine's head sits behind the opponent's end line, above the table, and fires one ball per
episode (frame T, SI units; the geometry is *choose*, the paper does not give it): nominal launch
speed, elevation (up from horizontal) and spin; the azimuth is set so that the straight line
from the head reaches y_T = aim_y at x_T = aim_x on the robot's half. A fixed machine keeps aim_y;
an oscillating one sweeps it over the robot's half with a triangle wave in the episode index
(``sweep_period`` episodes from left to right and back), as a rotating head does.

Machine variability: independent Gaussian errors on launch speed, elevation, azimuth, each spin
component and the head position. The defaults are calibrated on the paper's fixed machine
(FACTS.md: incoming balls within 46.6 mm in hitting position, speed deviation 0.92 m/s) with the
definitions in ``benchmarks/system_noise.py``; the calibration run is recorded in
``benchmarks/results/system_noise.json``.

Goal: [2.4, 0] for both (paper).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ttdrake.scenarios.base import OneGoal
from ttdrake.scenarios.launch import LaunchScenario, check_point
from ttdrake.scenarios.legality import HitWindow


@dataclass
class MachineConfig(OneGoal):
    """A ball machine's balls (frame T; the world's physics is not part of it)."""

    # m, launch point (x_T, y_T, z_T)
    head: list[float] = field(default_factory=lambda: [3.05, 0.0, 0.30])
    speed: float = 6.5  # m/s, nominal launch speed
    elevation: float = 14.0  # deg, nominal launch direction above the horizontal
    # rad/s, nominal w_B (w_y < 0: topspin)
    spin: list[float] = field(default_factory=lambda: [0.0, -40.0, 0.0])
    aim_x: float = 0.6  # m, x_T at which the aiming line reaches aim_y
    aim_y: float = 0.0  # m, y_T aimed at (the fixed spot, or the sweep's centre)
    sweep: float = 0.0  # m, half-width of the aim's sweep across y_T (0: fixed spot)
    sweep_period: int = 20  # episodes for one full sweep left -> right -> left
    speed_std: float = 0.41  # m/s, launch speed error
    elevation_std: float = 0.5  # deg, elevation error
    azimuth_std: float = 0.92  # deg, azimuth error
    spin_std: float = 5.0  # rad/s, error on each spin component
    head_std: float = 0.002  # m, launch point error on each axis
    goal: list[float] = field(default_factory=lambda: [2.4, 0.0])  # m, landing point (x_T, y_T)
    window: HitWindow = field(default_factory=HitWindow)  # hittable region on the hitting plane

    def __post_init__(self) -> None:
        self.head = check_point("MachineConfig.head", self.head, 3)
        self.spin = check_point("MachineConfig.spin", self.spin, 3)
        self.goal = check_point("MachineConfig.goal", self.goal, 2)
        for name in ("speed_std", "elevation_std", "azimuth_std", "spin_std", "head_std", "sweep"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"MachineConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.sweep_period < 2:
            raise ValueError(f"MachineConfig.sweep_period must be >= 2, got {self.sweep_period}")
        if not self.speed > 0.0:
            raise ValueError(f"MachineConfig.speed must be > 0, got {self.speed}")


def oscillating_config() -> MachineConfig:
    """The oscillating machine: aim swept over y_T in [-0.38, 0.38] m every 20 episodes.

    The aiming line crosses x_T = 0.6 at |y_T| <= 0.38, the balls bounce across most of the
    robot's half's width and reach the hitting plane at |y_T| up to about 0.5 m (the hit window
    keeps |y_T| <= 0.6).
    """
    return MachineConfig(sweep=0.38)


class BallMachine(LaunchScenario):
    """Incoming balls from a ball machine (one bounce, on the robot's half)."""

    config_type = MachineConfig
    default_name = "machine_fixed"

    def aim(self, episode: np.ndarray) -> np.ndarray:
        """The aimed y_T (m) for the episode indices: a triangle wave of amplitude ``sweep``."""
        c = self.config
        phase = (np.asarray(episode, dtype=np.int64) % c.sweep_period) / c.sweep_period
        tri = 1.0 - 4.0 * np.abs(phase - 0.5)  # -1 at phase 0, +1 at phase 0.5
        return c.aim_y + c.sweep * tri

    def draw_launch(
        self, rng: np.random.Generator, episode: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        c = self.config
        n = episode.size
        head = np.asarray(c.head, dtype=float) + c.head_std * rng.standard_normal((n, 3))
        azimuth = np.arctan2(self.aim(episode) - c.head[1], c.head[0] - c.aim_x)
        azimuth = azimuth + np.deg2rad(c.azimuth_std) * rng.standard_normal(n)
        elevation = np.deg2rad(c.elevation + c.elevation_std * rng.standard_normal(n))
        speed = c.speed + c.speed_std * rng.standard_normal(n)
        v = np.stack(
            [
                -speed * np.cos(elevation) * np.cos(azimuth),
                speed * np.cos(elevation) * np.sin(azimuth),
                speed * np.sin(elevation),
            ],
            axis=1,
        )
        w = np.asarray(c.spin, dtype=float) + c.spin_std * rng.standard_normal((n, 3))
        return np.concatenate([head, v, w], axis=1), np.zeros(n, dtype=np.int64)
