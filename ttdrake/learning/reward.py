"""The paper's reward and the goal-error metric, in SI units.

Tebbe et al. 2021: R(g_a, h, g_d) = -|g_d - g_a| - 0.07 h with lengths in mm. Here lengths are
metres, so R_SI = R_mm / 1000 (the weight 0.07 is dimensionless and unchanged).
"""

from __future__ import annotations

import numpy as np

HEIGHT_WEIGHT = 0.07  # weight of the ball height h halfway to the goal (paper)
NEVER_LANDED_ERROR = 1.0  # m, the goal error of a ball that never crosses the table plane


def reward(landing: np.ndarray, height: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """-|goal - landing| - 0.07 h for arrays (..., 2), (...), (..., 2); metres.

    A landing point of NaN (the ball never landed) scores the NEVER_LANDED_ERROR distance.
    """
    return -goal_error(landing, goal) - HEIGHT_WEIGHT * np.asarray(height, dtype=float)


def goal_error(landing: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Distance (m) from the goal to where the ball first crossed the table-surface plane.

    This is the benchmark's metric: misses count with their real crossing point (a ball in the
    net lands at the net), and a ball that never crosses scores NEVER_LANDED_ERROR.
    """
    d = np.linalg.norm(np.asarray(goal, dtype=float) - np.asarray(landing, dtype=float), axis=-1)
    return np.where(np.isnan(d), NEVER_LANDED_ERROR, d)


def finite_landing(landing: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """The landing point as the critic's target: where the ball never landed (NaN) it is put
    NEVER_LANDED_ERROR beyond the goal along x_T, so the targets stay finite and the distance to
    the goal is the benchmark's error for such a ball. Arrays (..., 2), metres."""
    landing = np.array(landing, dtype=float)
    goal = np.broadcast_to(np.asarray(goal, dtype=float), landing.shape)
    never = np.isnan(landing).any(axis=-1)
    landing[never] = goal[never] + np.array([NEVER_LANDED_ERROR, 0.0])
    return landing
