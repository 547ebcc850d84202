"""The compiled (numba) kernels of the per-frame estimation path and of the hit prediction,
re-exported from the modules beside the logic each speeds up (new code imports from those):

- ``flight_kernels``: the model vector (``K_*``, ``N_MODEL``, ``model_vector``), ``rk4``,
  ``table_bounce``, ``step_with_bounce``, ``transition``, ``bounce_jacobian``,
  ``step_transition``: the flight and table contact the others build on;
- ``ekf_kernels``: ``ekf_predict``, ``ekf_predict_cov``, ``ekf_mahalanobis2``, ``ekf_update``;
- ``hit_kernels``: ``hit_kernel``;
- ``spin_kernels``: ``spin_normal_fit``;
- ``camera_kernels``: ``project_distorted``, ``undistort_ideal``, ``triangulate_ideal``,
  ``triangulate_all``, ``roi_windows``;
- ``detection_kernels``: ``refine_blob``.

:func:`warm_up`, which compiles them all, stays here. The other names this module holds (``math``,
``njit``, the physics constants) are those it held as the single kernel module.
"""

from __future__ import annotations

import math  # noqa: F401 (re-exported: the former module's namespace)

import numpy as np
from numba import njit  # noqa: F401 (re-exported: the former module's namespace)

from ttdrake.estimation.camera_kernels import (  # noqa: F401 (re-exported)
    project_distorted,
    roi_windows,
    triangulate_all,
    triangulate_ideal,
    undistort_ideal,
)
from ttdrake.estimation.detection_kernels import refine_blob
from ttdrake.estimation.ekf_kernels import (  # noqa: F401 (re-exported)
    ekf_mahalanobis2,
    ekf_predict,
    ekf_predict_cov,
    ekf_update,
)
from ttdrake.estimation.flight_kernels import (  # noqa: F401 (re-exported)
    K_E,
    K_G,
    K_K,
    K_KD,
    K_KM,
    K_MU,
    K_R,
    K_TL,
    K_TW,
    N_MODEL,
    bounce_jacobian,
    model_vector,
    rk4,
    step_transition,
    step_with_bounce,
    table_bounce,
    transition,
)
from ttdrake.estimation.hit_kernels import hit_kernel
from ttdrake.estimation.spin_kernels import spin_normal_fit
from ttdrake.physics.bounce import SHELL_INERTIA_FACTOR, BounceModel  # noqa: F401 (re-exported)
from ttdrake.physics.flight import FlightParams
from ttdrake.physics.table import (  # noqa: F401 (re-exported)
    BALL_RADIUS,
    TABLE_LENGTH,
    TABLE_WIDTH,
)


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel with the argument types of the
    per-frame path, so that the first camera frame does not pay for it."""
    from ttdrake.physics.bounce import REALISTIC

    m = model_vector(FlightParams(), REALISTIC)
    x = np.array([1.0, 0.0, 0.05, -4.0, 0.0, -1.0])
    P = np.eye(6) * 1e-4
    w = np.array([0.0, 20.0, 0.0])
    ekf_predict(x.copy(), P.copy(), w.copy(), 1.0 / 150.0, m, 0.15, 0.08)
    p, cov = x[:3] + 0.001, np.eye(3) * 1e-6
    ekf_mahalanobis2(x, P, p, cov, 2.5e-7)
    ekf_update(x.copy(), P.copy(), p, cov, 2.5e-7)
    hit_kernel(x, P, w, m, -0.2, 0.005, 1.5, np.empty(9), np.empty((6, 6)))
    tau = np.arange(15) / 150.0
    y = x[:3] + np.outer(tau, x[3:])
    spin_normal_fit(tau, y, m, 0.002, np.zeros(3), 60.0, 20.0, 2, np.empty(9), np.empty((3, 3)))
    cams = np.zeros((2, 21))
    cams[:, 0:4] = (500.0, 500.0, 320.0, 256.0)
    cams[:, 4:13] = np.eye(3).reshape(9)
    cams[0, 13:16] = (0.0, 0.0, -3.0)
    cams[1, 13:16] = (0.3, 0.0, -3.0)
    triangulate_ideal(320.0, 256.0, 270.0, 256.0, cams, 2, np.empty(3), np.empty((4, 3)))
    project_distorted(cams[0], 0.1, 0.0, 0.0)
    roi_windows(x, w, P, 1.0 / 150.0, m, cams, np.array([640.0, 640.0]), np.empty((2, 3)))
    uv = np.array([[320.0, 256.0]])
    triangulate_all(
        uv, uv - [50.0, 0.0], cams, 2, np.array([-9.0, -9, -9, 9, 9, 9]), np.empty((1, 14))
    )
    step_with_bounce(1.0, 0.0, 0.3, -4.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0067, m, np.empty(9))
    hsv = np.zeros((25, 25, 3), np.uint8)
    hsv[10:14, 10:14] = (10, 240, 240)
    thr = np.array([22.0, 175.0, 150.0, 210.0, 60.0, 4.0, 4000.0, 0.45])
    refine_blob(hsv, 12.0, 12.0, thr, np.empty(3))
