"""Compiled (numba) spin fit: ``spin_normal_fit``, the alternating least-squares fit of the Magnus
term of ``spin_fit`` (``fit_spin``) on its normal equations; the model's terms are read from the
``flight_kernels`` vector (``K_*``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ttdrake.estimation.flight_kernels import K_G, K_KD, K_KM


@njit(cache=True)
def _cumtrapz2(y, tau, out):
    """Cumulative trapezoid integral of y (N, 3) along axis 0, from 0, into out."""
    out[0, 0] = out[0, 1] = out[0, 2] = 0.0
    for i in range(1, y.shape[0]):
        h = 0.5 * (tau[i] - tau[i - 1])
        for j in range(3):
            out[i, j] = out[i - 1, j] + h * (y[i, j] + y[i - 1, j])


@njit(cache=True)
def spin_normal_fit(tau, y, m, sig, w_prior, prior_sigma, along_sigma, iterations, sol, cov_w):
    """The alternating least squares of ``spin_fit.fit_spin`` on normal equations (9 unknowns:
    p0, v0, w). tau (N,) from 0, y (N, 3). Writes the solution into sol (9,) and the spin block
    of the inverse normal matrix into cov_w (3, 3); returns the RMS residual (m), or -1.0 if the
    fit failed (singular or not finite)."""
    n = tau.shape[0]
    # start: quadratic polynomial per axis (least squares via its 3x3 normal equations)
    V = np.empty((n, 3))
    for i in range(n):
        V[i, 0], V[i, 1], V[i, 2] = 1.0, tau[i], tau[i] * tau[i]
    coef = np.linalg.solve(V.T @ V, V.T @ y)
    v_hist = np.empty((n, 3))
    for i in range(n):
        for j in range(3):
            v_hist[i, j] = coef[1, j] + 2.0 * tau[i] * coef[2, j]
    kd, km, g = m[K_KD], m[K_KM], m[K_G]
    a_d = np.empty((n, 3))
    tmp = np.empty((n, 3))
    D = np.empty((n, 3))
    V2 = np.empty((n, 3))
    acc = np.empty((n, 3))
    N = np.zeros((9, 9))
    rhs = np.zeros(9)
    s2 = 1.0 / (sig * sig)
    rms = -1.0
    for _ in range(iterations):
        for i in range(n):
            vx, vy, vz = v_hist[i, 0], v_hist[i, 1], v_hist[i, 2]
            sp = math.sqrt(vx * vx + vy * vy + vz * vz)
            a_d[i, 0] = -kd * sp * vx
            a_d[i, 1] = -kd * sp * vy
            a_d[i, 2] = -kd * sp * vz - g
        _cumtrapz2(a_d, tau, tmp)
        _cumtrapz2(tmp, tau, D)
        _cumtrapz2(v_hist, tau, tmp)
        _cumtrapz2(tmp, tau, V2)
        # rows of A for sample i: [I, tau I, M_i] / sig with M_i = -km [V2_i]x; N = A^T A and
        # rhs = A^T b accumulated by 3 x 3 blocks
        N[:, :] = 0.0
        rhs[:] = 0.0
        S1 = S2 = 0.0
        Mi = np.empty((3, 3))
        for i in range(n):
            t = tau[i]
            a, b, c = V2[i, 0], V2[i, 1], V2[i, 2]
            Mi[0, 0], Mi[0, 1], Mi[0, 2] = 0.0, km * c, -km * b
            Mi[1, 0], Mi[1, 1], Mi[1, 2] = -km * c, 0.0, km * a
            Mi[2, 0], Mi[2, 1], Mi[2, 2] = km * b, -km * a, 0.0
            S1 += t
            S2 += t * t
            b0, b1, b2 = y[i, 0] - D[i, 0], y[i, 1] - D[i, 1], y[i, 2] - D[i, 2]
            rhs[0] += b0
            rhs[1] += b1
            rhs[2] += b2
            rhs[3] += t * b0
            rhs[4] += t * b1
            rhs[5] += t * b2
            for q in range(3):
                rhs[6 + q] += Mi[0, q] * b0 + Mi[1, q] * b1 + Mi[2, q] * b2
                for r in range(3):
                    N[r, 6 + q] += Mi[r, q]
                    N[3 + r, 6 + q] += t * Mi[r, q]
                    N[6 + r, 6 + q] += (
                        Mi[0, r] * Mi[0, q] + Mi[1, r] * Mi[1, q] + Mi[2, r] * Mi[2, q]
                    )
        for r in range(3):
            N[r, r] = n
            N[r, 3 + r] = S1
            N[3 + r, 3 + r] = S2
        for p in range(6):  # the lower triangle (the spin block is symmetric already)
            for q in range(p + 1, 9):
                N[q, p] = N[p, q]
        for p in range(9):
            rhs[p] *= s2
            for q in range(9):
                N[p, q] *= s2
        ps2 = 1.0 / (prior_sigma * prior_sigma)
        for r in range(3):
            N[6 + r, 6 + r] += ps2
            rhs[6 + r] += w_prior[r] * ps2
        vm = np.zeros(3)
        for i in range(n):
            for j in range(3):
                vm[j] += v_hist[i, j]
        vm /= n
        nv = max(math.sqrt(vm[0] ** 2 + vm[1] ** 2 + vm[2] ** 2), 1e-9)
        e_v = vm / nv
        as2 = 1.0 / (along_sigma * along_sigma)
        ewp = e_v[0] * w_prior[0] + e_v[1] * w_prior[1] + e_v[2] * w_prior[2]
        for p in range(3):
            rhs[6 + p] += e_v[p] * ewp * as2
            for q in range(3):
                N[6 + p, 6 + q] += e_v[p] * e_v[q] * as2
        s = np.linalg.solve(N, rhs)
        if not np.all(np.isfinite(s)):
            return -1.0
        sol[:] = s
        wx, wy, wz = s[6], s[7], s[8]
        # residual RMS of the position rows (m)
        ss = 0.0
        for i in range(n):
            a, b, c = V2[i, 0], V2[i, 1], V2[i, 2]
            # M_i w = km (w x V2_i)
            mx = km * (wy * c - wz * b)
            my = km * (wz * a - wx * c)
            mz = km * (wx * b - wy * a)
            t = tau[i]
            ex = s[0] + s[3] * t + mx - (y[i, 0] - D[i, 0])
            ey = s[1] + s[4] * t + my - (y[i, 1] - D[i, 1])
            ez = s[2] + s[5] * t + mz - (y[i, 2] - D[i, 2])
            ss += ex * ex + ey * ey + ez * ez
        rms = math.sqrt(ss / (3 * n))
        # velocity history from the new estimate
        for i in range(n):
            vx, vy, vz = v_hist[i, 0], v_hist[i, 1], v_hist[i, 2]
            acc[i, 0] = a_d[i, 0] + km * (wy * vz - wz * vy)
            acc[i, 1] = a_d[i, 1] + km * (wz * vx - wx * vz)
            acc[i, 2] = a_d[i, 2] + km * (wx * vy - wy * vx)
        _cumtrapz2(acc, tau, tmp)
        for i in range(n):
            for j in range(3):
                v_hist[i, j] = s[3 + j] + tmp[i, j]
    cov_w[:, :] = np.linalg.inv(N)[6:9, 6:9]
    return rms
