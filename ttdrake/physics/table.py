"""Table geometry, the paper's table frame T, and the recorded-data frame G.

Frame T (Tebbe et al. 2021, metres here): origin on the playing surface at the middle of the
robot's end line; x along the table towards the opponent (0 robot end line, 1.37 net, 2.74
opponent end line); y across, to the left seen from the robot (-0.7625 .. +0.7625); z up.

Frame G (``shared/data/gdm``): origin at the table centre on the surface, y along the length,
x across, z up. With both right-handed: x_T = y_G + 1.37, y_T = -x_G, z_T = z_G; velocities and
spins rotate the same way without the offset.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# ITTF table (FACTS.md): 2740 x 1525 mm, surface 760 mm above the floor, net 152.5 mm high, posts
# 152.5 mm outside the side lines.
TABLE_LENGTH = 2.74  # m, along x_T
TABLE_WIDTH = 1.525  # m, along y_T
TABLE_HEIGHT = 0.76  # m, surface above the floor
NET_HEIGHT = 0.1525  # m, above the surface
NET_OVERHANG = 0.1525  # m, posts outside each side line
TABLE_THICKNESS = 0.025  # m, top plate (ITTF minimum is 25 mm for competition tables)
NET_X = TABLE_LENGTH / 2.0  # m, the net plane in frame T

# Ball (FACTS.md): 40 mm diameter, 2.7 g.
BALL_RADIUS = 0.020  # m
BALL_MASS = 0.0027  # kg

# The hitting plane: the robot hits the ball when its centre crosses x_T = HIT_PLANE_X, moving
# towards the robot (choose: FACTS.md puts the paper's hits at or behind the end line, x_T about
# -0.3 to 0). Scenarios report hitting states on this plane; the KR6 base is placed for it.
HIT_PLANE_X = -0.20  # m


@dataclass(frozen=True)
class TableGeometry:
    """Dimensions of the table in frame T (all metres).

    ``surface_z`` and ``net_mounted`` describe a real table that differs from the nominal one
    (its surface a few centimetres off the height frame T was calibrated for, or no net up).
    Only ``simulate.sample_flight`` honours them; the batched scene engine models the nominal
    table, and ``PhysicsConfig.param_vector`` refuses any other."""

    length: float = TABLE_LENGTH  # along x_T
    width: float = TABLE_WIDTH  # along y_T
    net_height: float = NET_HEIGHT  # net top above the surface
    net_overhang: float = NET_OVERHANG  # net posts beyond each side line
    thickness: float = TABLE_THICKNESS  # top plate, for the "ball inside the table" check
    floor_z: float = -TABLE_HEIGHT  # floor in frame T
    surface_z: float = 0.0  # height of the playing surface in frame T (0: nominal)
    net_mounted: bool = True  # whether the net is up

    @property
    def nominal_surface(self) -> bool:
        """True for the surface the scene engine models: at z_T = 0 with the net up."""
        return self.surface_z == 0.0 and self.net_mounted

    @property
    def net_x(self) -> float:
        return self.length / 2.0

    @property
    def net_half_length(self) -> float:
        """Half the net's length along y (side line plus the post overhang)."""
        return self.width / 2.0 + self.net_overhang

    def on_table(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """True where the point (x, y) lies on the playing surface (lines included)."""
        return (x >= 0.0) & (x <= self.length) & (np.abs(y) <= self.width / 2.0)

    def on_opponent_half(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """True on the opponent's half: net_x < x <= length, |y| <= width / 2."""
        return (x > self.net_x) & (x <= self.length) & (np.abs(y) <= self.width / 2.0)

    def on_robot_half(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """True on the robot's own half: 0 <= x <= net_x, |y| <= width / 2."""
        return (x >= 0.0) & (x <= self.net_x) & (np.abs(y) <= self.width / 2.0)


# Rotation taking vectors from frame G to frame T: x_T = y_G, y_T = -x_G, z_T = z_G.
R_TG = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
p_TG = np.array([NET_X, 0.0, 0.0])  # origin of G (table centre) expressed in T


def position_G_to_T(p_G: np.ndarray) -> np.ndarray:
    """Positions (..., 3) from the recorded-data frame G to the table frame T."""
    return np.asarray(p_G, dtype=float) @ R_TG.T + p_TG


def position_T_to_G(p_T: np.ndarray) -> np.ndarray:
    """Positions (..., 3) from the table frame T to the recorded-data frame G."""
    return (np.asarray(p_T, dtype=float) - p_TG) @ R_TG


def vector_G_to_T(v_G: np.ndarray) -> np.ndarray:
    """Free vectors (velocities, spins) (..., 3) from frame G to frame T."""
    return np.asarray(v_G, dtype=float) @ R_TG.T


def vector_T_to_G(v_T: np.ndarray) -> np.ndarray:
    """Free vectors (velocities, spins) (..., 3) from frame T to frame G."""
    return np.asarray(v_T, dtype=float) @ R_TG
