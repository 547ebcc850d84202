"""The KR 6 R900 sixx description that the planner, the RSI guard and fence, the emulator and the
simulated plant share, written once: the joint table (origins, axes), the joint limits, the
ready pose, the racket mount on the A6 flange, and the forward kinematics chained from them.

Drake's MultibodyPlant is built from these values when it is loaded (``urdf_text`` writes the
URDF's joints; ``robot.add_robot_model`` welds the racket's centre at R_6R, p_6R), and
tests/kinematics/test_kr6_single_source.py changes them in place and finds every consumer
following. The files models/kr6r900sixx.urdf and models/racket.sdf carry the same numbers for
tools that load them alone; tests/kinematics/test_kr6_description.py keeps them equal.

pydrake-free on purpose: the RSI emulator imports it and must start quickly in its own process.
``ttdrake.kinematics.robot`` documents why these values were chosen (base pose, racket pitch,
ready pose scans); this module is only where they are written down once.

Frames: 6 is the A6 flange (``link_6`` of models/kr6r900sixx.urdf, x_6 the flange normal), R
the racket frame (``racket_centre`` of models/racket.sdf: the blade centre, x_R the face normal).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

NUM_JOINTS = 6

#: Joint origins (m) in the previous link frame, A1..A6 (A1's in the base frame K: the mounting
#: flange of the base, z up), and the joint axes (unit vectors in the joint frame). Joint angle
#: = controller axis angle, no offsets (FACTS.md, "KR 6 R900 sixx kinematics"). At q = 0 the
#: arm points along +x_K.
JOINT_ORIGINS = np.array(
    [
        [0.0, 0.0, 0.400],
        [0.025, 0.0, 0.0],
        [0.455, 0.0, 0.0],
        [0.0, 0.0, 0.035],
        [0.420, 0.0, 0.0],
        [0.080, 0.0, 0.0],
    ]
)
JOINT_AXES = np.array(
    [
        [0.0, 0.0, -1.0],
        [0.0, 1.0, 0.0],
        [0.0, 1.0, 0.0],
        [-1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [-1.0, 0.0, 0.0],
    ]
)

#: Joint position limits (rad) and speed limits (rad/s) of the public description (FACTS.md).
Q_MIN = np.deg2rad([-170.0, -190.0, -120.0, -185.0, -120.0, -350.0])
Q_MAX = np.deg2rad([170.0, 45.0, 156.0, 185.0, 120.0, 350.0])
QD_MAX = np.deg2rad([360.0, 300.0, 360.0, 381.0, 388.0, 615.0])
#: Acceleration limits (rad/s^2): KUKA publishes none; the values one public driver uses.
QDD_MAX = np.array([21.7, 6.9, 31.4, 133.0, 136.0, 268.0])

#: Ready pose (rad, A1..A6): forearm up, the racket upright above the wrist, the face towards the
#: opponent. It is also the pose RSI starts from: the KRL program moves the arm there (PTP)
#: before RSI_ON, so the +-90 deg correction window is centred on it.
Q_READY = np.array([0.1048, 0.138, -1.6106, -0.1047, 0.8393, -0.0785])

#: The racket's L-bracket is pitched by this angle about y_6 (rad).
RACKET_PITCH = float(np.deg2rad(25.0))


def _y_rotation(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


#: Orientation of the racket frame in the flange frame, R_6R = Ry(RACKET_PITCH).
R_6R = _y_rotation(RACKET_PITCH)
#: Racket centre in the flange frame (m): the bracket's (0.03, 0, 0.15) m, pitched.
p_6R = R_6R @ np.array([0.03, 0.0, 0.15])


def axis_angle_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix for a rotation by ``angle`` (rad) about the unit vector ``axis``."""
    x, y, z = axis
    c, s = np.cos(angle), np.sin(angle)
    C = 1.0 - c
    return np.array(
        [
            [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
            [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
            [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
        ]
    )


def link_frames(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The frames of link_1 .. link_6 at joint angles ``q`` (rad), chained from the joint table:
    their origins p_Ki (6, 3), m, and orientations R_Ki (6, 3, 3), in the base frame K."""
    q = np.asarray(q, dtype=float)
    if q.shape != (NUM_JOINTS,):
        raise ValueError(f"expected {NUM_JOINTS} joint angles, got shape {q.shape}")
    R = np.eye(3)
    p = np.zeros(3)
    origins = np.empty((NUM_JOINTS, 3))
    rotations = np.empty((NUM_JOINTS, 3, 3))
    for i in range(NUM_JOINTS):
        p = p + R @ JOINT_ORIGINS[i]
        origins[i] = p
        R = R @ axis_angle_matrix(JOINT_AXES[i], q[i])
        rotations[i] = R
    return origins, rotations


def joint_chain(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The chain of the joint table at joint angles ``q`` (rad): (p_KJ (6, 3), the origin of
    joint i's frame in K for i = 1..6 with A6's the flange origin, m; R_K6, the flange's
    orientation)."""
    origins, rotations = link_frames(q)
    return origins, rotations[-1]


def urdf_text(path: str | Path) -> str:
    """The URDF at ``path`` (models/kr6r900sixx.urdf) with each joint_aN's origin, axis and
    position and speed limits written from this module as it is now: the MultibodyPlant that
    ``ttdrake.kinematics.robot`` loads is built from this description, whatever the file says
    (tests/kinematics/test_kr6_description.py keeps the file equal to it for other tools)."""
    text = Path(path).read_text()

    def joint(match: re.Match) -> str:
        i = int(match.group(1)) - 1
        body = match.group(2)
        xyz = " ".join(repr(float(v)) for v in JOINT_ORIGINS[i])
        axis = " ".join(repr(float(v)) for v in JOINT_AXES[i])
        body = re.sub(r'<origin xyz="[^"]*"', f'<origin xyz="{xyz}"', body)
        body = re.sub(r'<axis xyz="[^"]*"', f'<axis xyz="{axis}"', body)
        body = re.sub(r'lower="[^"]*"', f'lower="{float(Q_MIN[i])!r}"', body)
        body = re.sub(r'upper="[^"]*"', f'upper="{float(Q_MAX[i])!r}"', body)
        body = re.sub(r'velocity="[^"]*"', f'velocity="{float(QD_MAX[i])!r}"', body)
        return f'<joint name="joint_a{i + 1}"{body}</joint>'

    text, n = re.subn(r'<joint name="joint_a(\d)"(.*?)</joint>', joint, text, flags=re.S)
    if n != NUM_JOINTS:
        raise ValueError(f"{path}: expected {NUM_JOINTS} joints joint_a1..a6, found {n}")
    return text


__all__ = [
    "JOINT_AXES",
    "JOINT_ORIGINS",
    "NUM_JOINTS",
    "QDD_MAX",
    "QD_MAX",
    "Q_MAX",
    "Q_MIN",
    "Q_READY",
    "RACKET_PITCH",
    "R_6R",
    "axis_angle_matrix",
    "joint_chain",
    "link_frames",
    "p_6R",
    "urdf_text",
]
