"""KUKA KR 6 R900 sixx joint limits and a small forward-kinematics model for the RSI safety checks.

All values come from the public ROS-Industrial description of the KR 6 R900 sixx (see
``shared/design/FACTS.md``, "KR 6 R900 sixx kinematics"); acceleration limits are the values one
public driver uses (KUKA does not publish them). Units are SI: radians, rad/s, rad/s^2, metres.

The forward kinematics here lets the RSI driver fence the racket position without depending on
the planning stack (pydrake): ``ttdrake.kinematics.kr6.joint_chain`` (the one KR6 description,
pydrake-free: its joint table, limits and racket mount p_6R) from the robot base frame K (the
mounting flange of the base, z up) to the A6 flange, plus the racket mount. The planning code
uses the URDF's MultibodyPlant, checked against the same description by a test (the wrist,
flange and racket points against its ``link_5``, ``link_6`` and ``racket_centre`` frames).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ttdrake.kinematics.kr6 import (
    JOINT_ORIGINS,
    NUM_JOINTS,
    Q_MAX,
    Q_MIN,
    QD_MAX,
    QDD_MAX,
    joint_chain,
    p_6R,
)

#: The limits and the joint table are ``ttdrake.kinematics.kr6``'s (one KR6 description); the
#: names here are the RSI side's.
V_MAX = QD_MAX  # rad/s
A_MAX = QDD_MAX  # rad/s^2


def mount_p_6R() -> tuple[float, float, float]:
    """Racket centre in the A6 flange frame 6 (m), as ``ttdrake.kinematics.kr6.p_6R`` is now: the
    blade centre of the pitched L-bracket mount, Ry(25 deg) (0.03, 0, 0.15) m, about (0.09, 0,
    0.123) m. The fence's default point. (It was (0.15, 0, 0), on the flange axis, 137 mm from
    the real blade centre.)"""
    return tuple(float(v) for v in p_6R)


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits used by the RSI driver and emulator (radians, rad/s, rad/s^2)."""

    q_min: np.ndarray = field(default_factory=lambda: Q_MIN.copy())
    q_max: np.ndarray = field(default_factory=lambda: Q_MAX.copy())
    v_max: np.ndarray = field(default_factory=lambda: V_MAX.copy())
    a_max: np.ndarray = field(default_factory=lambda: A_MAX.copy())

    def __post_init__(self) -> None:
        for name in ("q_min", "q_max", "v_max", "a_max"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (NUM_JOINTS,) or not np.all(np.isfinite(value)):
                raise ValueError(f"JointLimits.{name} must be 6 finite numbers, got {value!r}")
            object.__setattr__(self, name, value)
        if np.any(self.q_min >= self.q_max):
            raise ValueError("JointLimits: every q_min must be below q_max")
        if np.any(self.v_max <= 0.0) or np.any(self.a_max <= 0.0):
            raise ValueError("JointLimits: speed and acceleration limits must be positive")


KR6_LIMITS = JointLimits()


def flange_pose(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose of the A6 flange frame 6 in the base frame K: (p_K6 in metres, R_K6)."""
    origins, R_K6 = joint_chain(q)
    return origins[-1].copy(), R_K6


def kuka_abc(R: np.ndarray) -> np.ndarray:
    """KUKA A, B, C angles (rad) of a rotation matrix: R = Rz(A) Ry(B) Rx(C)."""
    return np.array(
        [
            np.arctan2(R[1, 0], R[0, 0]),
            np.arctan2(-R[2, 0], np.hypot(R[2, 1], R[2, 2])),
            np.arctan2(R[2, 1], R[2, 2]),
        ]
    )


def forward_kinematics(q: np.ndarray, p_6R: tuple[float, float, float] | None = None) -> dict:
    """Key points of the KR6 in the robot base frame K for joint angles ``q`` (rad).

    Returns a dict of 3-vectors (metres, expressed in K): ``p_KW`` the wrist centre (A5 axis),
    ``p_K6`` the A6 flange origin and ``p_KR`` the racket centre (``p_6R`` in the flange frame 6;
    None: the mount's, :func:`mount_p_6R`).
    """
    p_6R = mount_p_6R() if p_6R is None else p_6R
    origins, R_K6 = joint_chain(q)
    return {
        "p_KW": origins[4].copy(),
        "p_K6": origins[5].copy(),
        "p_KR": origins[5] + R_K6 @ np.asarray(p_6R, dtype=float),
    }


@dataclass(frozen=True)
class WorkspaceFence:
    """Axis-aligned box in the robot base frame K (metres) that the wrist, flange and racket centre
    must stay inside. The default box only keeps the arm above its mounting plate and inside its
    reach; a real cell should use a tighter box that excludes the table and the cameras.

    The default box admits every 4 ms command of the strokes the planner accepts: on 60 seeded
    draws of each scenario (uniform actions) their points stayed within x_K 0.26 .. 0.79 m,
    |y_K| <= 0.65 m and z_K 0.45 .. 1.15 m, at least 0.4 m inside every face (a test re-checks
    serve and ball-machine strokes)."""

    p_min: tuple[float, float, float] = (-1.2, -1.2, 0.05)
    p_max: tuple[float, float, float] = (1.2, 1.2, 1.6)
    p_6R: tuple[float, float, float] = field(default_factory=mount_p_6R)  # m, racket centre in 6

    def contains(self, q: np.ndarray) -> bool:
        """True when every checked point of the arm at joint angles ``q`` (rad) is in the box."""
        return self.margin(q) >= 0.0

    def margin(self, q: np.ndarray) -> float:
        """The smallest distance (m) from a checked point (wrist, flange, racket centre) of the
        arm at ``q`` (rad) to a face of the box: >= 0 inside, < 0 outside. A joint move of
        ``dq`` moves no point by more than :meth:`reach_m` * sum(|dq|), so every ``q + dq`` with
        ``reach_m() * sum(|dq|) < margin(q)`` is inside too (the RSI guard's shortcut)."""
        origins, R_K6 = joint_chain(q)
        points = np.vstack([origins[4:6], origins[5] + R_K6 @ np.asarray(self.p_6R)])
        return float(min(np.min(points - self.p_min), np.min(self.p_max - points)))

    def reach_m(self) -> float:
        """An upper bound (m) of the distance from any joint axis to any checked point, in any
        configuration: the chain's lengths from joint 1's origin on, plus the racket mount."""
        return float(np.sum(np.linalg.norm(JOINT_ORIGINS[1:], axis=1)) + np.linalg.norm(self.p_6R))
