"""Compiled (numba) kernels of the EKF's per-frame work (``ekf.BallEKF``), on the flight, contact
and transition of ``flight_kernels``:

- ``ekf_predict`` / ``ekf_predict_cov``: the EKF's time update (state, spin reset at a
  bounce, covariance with isotropic or full process noise);
- ``ekf_mahalanobis2`` / ``ekf_update``: the Mahalanobis distance and the position update.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ttdrake.estimation.flight_kernels import step_transition, step_with_bounce


@njit(cache=True)
def ekf_predict(x, P, w, dt, m, accel_sigma, bounce_velocity_sigma):
    """EKF time update over dt > 0 in place on x (6,), P (6, 6), w (3,) with isotropic noise:
    ``ekf_predict_cov`` with Qa = accel_sigma^2 I, Qb = bounce_velocity_sigma^2 I.
    Returns the contact time from the start, or -1.0 without a contact."""
    Qa = np.eye(3) * accel_sigma**2
    Qb = np.eye(3) * bounce_velocity_sigma**2
    return ekf_predict_cov(x, P, w, dt, m, Qa, Qb)


@njit(cache=True)
def ekf_predict_cov(x, P, w, dt, m, Qa, Qb):
    """EKF time update over dt > 0 in place on x (6,), P (6, 6), w (3,) (``BallEKF.predict``):
    white-acceleration noise of intensity Qa (3, 3; m^2/s^3) over the step, and Qb (3, 3;
    m^2/s^2) added to the velocity covariance at a table contact. Returns the contact time from
    the start, or -1.0 without a contact."""
    s = np.empty(9)
    tau = step_with_bounce(x[0], x[1], x[2], x[3], x[4], x[5], w[0], w[1], w[2], dt, m, s)
    F = np.empty((6, 6))
    step_transition(x, w, s[:6], s[6:], tau, dt, m, F)
    Pn = F @ P @ F.T
    for i in range(3):
        for j in range(3):
            q = Qa[i, j]
            Pn[i, j] += q * dt**3 / 3.0
            Pn[i, 3 + j] += q * dt**2 / 2.0
            Pn[3 + i, j] += q * dt**2 / 2.0
            Pn[3 + i, 3 + j] += q * dt
            if tau >= 0.0:
                Pn[3 + i, 3 + j] += Qb[i, j]
    for i in range(6):
        for j in range(6):
            P[i, j] = 0.5 * (Pn[i, j] + Pn[j, i])
    x[:] = s[:6]
    w[:] = s[6:]
    return tau


@njit(cache=True)
def _solve3(S, y):
    """S^-1 y for a symmetric positive 3x3 S by Cholesky (NaN if S is not positive)."""
    l00 = math.sqrt(S[0, 0]) if S[0, 0] > 0.0 else math.nan
    l10 = S[1, 0] / l00
    l20 = S[2, 0] / l00
    d1 = S[1, 1] - l10 * l10
    l11 = math.sqrt(d1) if d1 > 0.0 else math.nan
    l21 = (S[2, 1] - l20 * l10) / l11
    d2 = S[2, 2] - l20 * l20 - l21 * l21
    l22 = math.sqrt(d2) if d2 > 0.0 else math.nan
    z0 = y[0] / l00
    z1 = (y[1] - l10 * z0) / l11
    z2 = (y[2] - l20 * z0 - l21 * z1) / l22
    x2 = z2 / l22
    x1 = (z1 - l21 * x2) / l11
    x0 = (z0 - l10 * x1 - l20 * x2) / l00
    return x0, x1, x2


@njit(cache=True)
def _innovation(x, P, p_meas, cov, floor2):
    """(S, y): the innovation covariance of a position measurement (3, 3; the measurement's
    ``cov`` plus ``floor2`` on the diagonal) and the innovation p_meas - p (3,)."""
    S = P[:3, :3] + cov
    y = np.empty(3)
    for i in range(3):
        S[i, i] += floor2
        y[i] = p_meas[i] - x[i]
    return S, y


@njit(cache=True)
def ekf_mahalanobis2(x, P, p_meas, cov, floor2):
    """y^T S^-1 y of a position measurement (``BallEKF.mahalanobis2``)."""
    S, y = _innovation(x, P, p_meas, cov, floor2)
    a = _solve3(S, y)
    return y[0] * a[0] + y[1] * a[1] + y[2] * a[2]


@njit(cache=True)
def ekf_update(x, P, p_meas, cov, floor2):
    """Position update in place (``BallEKF.update``); False (state untouched) if not finite."""
    S, y = _innovation(x, P, p_meas, cov, floor2)
    # K^T = S^-1 P[:3, :]: solve per column of P[:3, :]
    Kt = np.empty((3, 6))
    col = np.empty(3)
    for j in range(6):
        col[0], col[1], col[2] = P[0, j], P[1, j], P[2, j]
        a = _solve3(S, col)
        Kt[0, j], Kt[1, j], Kt[2, j] = a[0], a[1], a[2]
    xn = np.empty(6)
    Pn = np.empty((6, 6))
    for i in range(6):
        xn[i] = x[i] + Kt[0, i] * y[0] + Kt[1, i] * y[1] + Kt[2, i] * y[2]
        for j in range(6):
            Pn[i, j] = P[i, j] - (Kt[0, i] * P[0, j] + Kt[1, i] * P[1, j] + Kt[2, i] * P[2, j])
    if not (np.all(np.isfinite(xn)) and np.all(np.isfinite(Pn))):
        return False
    x[:] = xn
    for i in range(6):
        for j in range(6):
            P[i, j] = 0.5 * (Pn[i, j] + Pn[j, i])
    return True
