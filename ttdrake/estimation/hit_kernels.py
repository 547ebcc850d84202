"""Compiled (numba) hit prediction (``hit_prediction.predict_hit``): ``hit_kernel``, the flight
with covariance to the hitting plane, on the flight, contact and transition of ``flight_kernels``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ttdrake.estimation.flight_kernels import step_transition, step_with_bounce


@njit(cache=True)
def hit_kernel(x, P, w, m, x_plane, dt, t_max, out_state, out_C):
    """Flight of (x, w) with covariance P to the plane x_T = x_plane (``predict_hit``): steps of
    dt with bounces; the crossing located in the last step by bisection (30 halvings). Writes
    (p, v, w) at the crossing into out_state (9,) and the propagated covariance into out_C;
    returns the time to the crossing (s), or -1.0 if it is not reached."""
    cur = np.empty(6)
    ws = np.empty(3)
    cur[:] = x[:6]
    ws[:] = w[:3]
    C = P.copy()
    F = np.empty((6, 6))
    s = np.empty(9)
    sm = np.empty(9)
    elapsed = 0.0
    while elapsed < t_max:
        tau = step_with_bounce(
            cur[0], cur[1], cur[2], cur[3], cur[4], cur[5], ws[0], ws[1], ws[2], dt, m, s
        )
        if s[0] <= x_plane:
            lo, hi = 0.0, dt
            for _ in range(30):
                mid = 0.5 * (lo + hi)
                step_with_bounce(
                    cur[0], cur[1], cur[2], cur[3], cur[4], cur[5], ws[0], ws[1], ws[2], mid, m, sm
                )
                if sm[0] > x_plane:
                    lo = mid
                else:
                    hi = mid
            h = 0.5 * (lo + hi)
            tau = step_with_bounce(
                cur[0], cur[1], cur[2], cur[3], cur[4], cur[5], ws[0], ws[1], ws[2], h, m, s
            )
            step_transition(cur, ws, s[:6], s[6:], tau, h, m, F)
            out_C[:, :] = F @ C @ F.T
            out_state[:] = s
            return elapsed + h
        step_transition(cur, ws, s[:6], s[6:], tau, dt, m, F)
        C = F @ C @ F.T
        cur[:] = s[:6]
        ws[:] = s[6:]
        elapsed += dt
        if cur[2] < -1.0 or cur[3] >= 0.0:
            break
    return -1.0
