"""The KR 6 R900 sixx facts that the planner, the RSI guard, the emulator and the simulated plant
share: the ready pose and the racket mount on the A6 flange.

pydrake-free on purpose: the RSI emulator imports it and must start quickly in its own process.
``ttdrake.kinematics.robot`` documents why these values were chosen (base pose, racket pitch,
ready pose scans); this module is only where they are written down once.

Frames: 6 is the A6 flange (``link_6`` of models/kr6r900sixx.urdf, x_6 the flange normal), R
the racket frame (``racket_centre`` of models/racket.sdf: the blade centre, x_R the face normal).
"""

from __future__ import annotations

import numpy as np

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

__all__ = ["Q_READY", "RACKET_PITCH", "R_6R", "p_6R"]
