"""Closed-form forward and inverse kinematics of the KR 6 R900 sixx (spherical wrist).

The closed form of the joint table of ``ttdrake.kinematics.kr6`` (its lengths are read from
there; tests check it against the chain and the URDF), all in the base frame K. At q = 0 the
arm points along +x_K. With Rz, Ry, Rx the elementary rotations:

    R_K3 = Rz(-q1) Ry(q2 + q3)                  (A1 turns about -z, A2 and A3 about +y)
    R_36 = Rx(-q4) Ry(q5) Rx(-q6)               (A4 and A6 about -x, A5 about +y)
    p_KW = Rz(-q1) ([0.025, 0, 0.400] + Ry(q2) [0.455, 0, 0] + Ry(q2 + q3) [0.420, 0, 0.035])

W is the wrist centre (the A5 axis on the A4 axis); the flange 6 lies 0.080 m beyond it along
x_6. The inverse has up to eight branches (shoulder front/back, elbow up/down, wrist flip),
plus +-2 pi copies of A4 and A6 inside their wide ranges. ``ttdrake.kinematics.ik`` uses this to
warm-start Drake's InverseKinematics on the chosen branch.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ttdrake.kinematics.kr6 import JOINT_ORIGINS


class Lengths(NamedTuple):
    """The closed form's lengths (m) and the forearm's offset angle (rad), read from the one
    joint table (``ttdrake.kinematics.kr6.JOINT_ORIGINS``) when a function is called, so a changed
    table reaches the closed form (tests/kinematics/test_kr6_single_source.py)."""

    a1_z: float  # 0.400: A2 axis above the base
    a2_x: float  # 0.025: A2 axis in front of the A1 axis
    upper_arm: float  # 0.455: A2 to A3
    forearm_x: float  # 0.420: A4 origin to the wrist centre along x_4
    forearm_z: float  # 0.035: A3 to the A4 axis along z_3
    flange: float  # 0.080: wrist centre to the flange face
    forearm: float  # A3 to the wrist centre
    phi: float  # forearm offset angle

    @property
    def wrist_reach(self) -> float:
        """m, 0.9015: the farthest the wrist centre gets from the A1 axis."""
        return self.a2_x + self.upper_arm + self.forearm


def lengths() -> Lengths:
    """The closed form's lengths from the joint table as it is now."""
    o = JOINT_ORIGINS
    fx, fz = float(o[4, 0]), float(o[3, 2])
    return Lengths(
        float(o[0, 2]),
        float(o[1, 0]),
        float(o[2, 0]),
        fx,
        fz,
        float(o[5, 0]),
        float(np.hypot(fx, fz)),  # numpy's, as before: the same last bit
        float(np.arctan2(fz, fx)),
    )


def rot_x(t: float) -> np.ndarray:
    """Rotation matrix about x by t (rad)."""
    c, s = np.cos(t), np.sin(t)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(t: float) -> np.ndarray:
    """Rotation matrix about y by t (rad)."""
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(t: float) -> np.ndarray:
    """Rotation matrix about z by t (rad)."""
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def wrist_centre(q: np.ndarray, L: Lengths | None = None) -> np.ndarray:
    """p_KW, the wrist centre in the base frame (m) at joint angles q (rad); ``L``: the lengths
    when the caller has them (None: read now)."""
    L = lengths() if L is None else L
    R1 = rot_z(-q[0])
    return R1 @ (
        np.array([L.a2_x, 0.0, L.a1_z])
        + rot_y(q[1]) @ np.array([L.upper_arm, 0.0, 0.0])
        + rot_y(q[1] + q[2]) @ np.array([L.forearm_x, 0.0, L.forearm_z])
    )


def flange_pose(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R_K6, p_K6): the A6 flange's orientation and position in the base frame."""
    R_K6 = rot_z(-q[0]) @ rot_y(q[1] + q[2]) @ rot_x(-q[3]) @ rot_y(q[4]) @ rot_x(-q[5])
    L = lengths()
    return R_K6, wrist_centre(q, L) + L.flange * R_K6[:, 0]


def inverse_flange(R_K6: np.ndarray, p_K6: np.ndarray) -> list[list[float]]:
    """Every joint solution (rad, A4 and A6 in [-pi, pi]) that puts the flange at (R_K6, p_K6).

    Joint limits are not applied here; an empty list means the wrist centre is out of reach.
    """
    # Scalar math with the math module: numpy's per-call cost dominates on single numbers.
    L = lengths()
    upper, fore = L.upper_arm, L.forearm
    p_KW = np.asarray(p_K6, float) - L.flange * np.asarray(R_K6, float)[:, 0]
    x, y, z = (float(c) for c in p_KW)
    solutions = []
    for shoulder in (1.0, -1.0):
        q1 = -math.atan2(shoulder * y, shoulder * x)
        u = shoulder * math.hypot(x, y) - L.a2_x
        v = z - L.a1_z
        c = (u * u + v * v - upper**2 - fore**2) / (2.0 * upper * fore)
        if abs(c) > 1.0:
            continue
        for elbow in (1.0, -1.0):
            d = elbow * math.acos(c)
            a = math.atan2(v, u) - math.atan2(fore * math.sin(d), upper + fore * math.cos(d))
            q2 = -a
            s = L.phi - (a + d)  # q2 + q3
            M = (rot_z(-q1) @ rot_y(s)).T @ R_K6  # R_36 = Rx(-q4) Ry(q5) Rx(-q6)
            m00, m01, m02 = float(M[0, 0]), float(M[0, 1]), float(M[0, 2])
            m10, m11, m20, m21 = float(M[1, 0]), float(M[1, 1]), float(M[2, 0]), float(M[2, 1])
            c5 = min(max(m00, -1.0), 1.0)
            for flip in (1.0, -1.0):
                q5 = flip * math.acos(c5)
                s5 = math.sin(q5)
                if abs(s5) < 1e-9:  # wrist singular: put all the roll on A6
                    q4, q6 = 0.0, -math.atan2(m21, m11)
                else:
                    q6 = -math.atan2(m01 / s5, m02 / s5)
                    q4 = -math.atan2(m10 / s5, -m20 / s5)
                solutions.append([q1, q2, s - q2, q4, q5, q6])
    return solutions


# A4 and A6 may also sit one turn further either way (their ranges exceed 2 pi): every pair of
# shifts, A4's outer, in the order (0, 0), (0, 2 pi), (0, -2 pi), (2 pi, 0), ...
_TURNS = np.array([0.0, 2.0 * np.pi, -2.0 * np.pi])
_SHIFTS = np.zeros((9, 6))
_SHIFTS[:, 3] = np.repeat(_TURNS, 3)
_SHIFTS[:, 5] = np.tile(_TURNS, 3)


def inverse_within_limits(
    R_K6: np.ndarray, p_K6: np.ndarray, q_min: np.ndarray, q_max: np.ndarray
) -> np.ndarray:
    """Solutions of ``inverse_flange`` with A4/A6 shifted by +-2 pi, kept if inside the limits:
    shape (m, 6), in ``inverse_flange``'s order with the shifts innermost (m may be 0)."""
    solutions = inverse_flange(R_K6, p_K6)
    if not solutions:
        return np.zeros((0, 6))
    q = (np.asarray(solutions)[:, None, :] + _SHIFTS[None, :, :]).reshape(-1, 6)
    return q[np.all((q >= q_min) & (q <= q_max), axis=1)]
