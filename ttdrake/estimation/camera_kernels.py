"""Compiled (numba) camera geometry of the per-frame path. A camera is one row of the table
``triangulation.camera_rows``: fx, fy, cx, cy, R_TC (9, row-major), p_TC (3), k1, k2, p1, p2, k3.

- ``project_distorted`` / ``undistort_ideal``: ``CameraModel.project`` and OpenCV's iterative
  undistortion;
- ``triangulate_ideal``: midpoint + Gauss-Newton triangulation of one pair of ideal pixels;
- ``triangulate_all``: every (left, right) pair of a frame's detections
  (``triangulation.triangulate``);
- ``roi_windows``: the tracker's search windows, the state advanced by
  ``flight_kernels.step_with_bounce`` and projected into each camera.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ttdrake.estimation.flight_kernels import K_R, step_with_bounce


@njit(cache=True)
def project_distorted(row, px, py, pz):
    """Distorted pixel (u, v) and depth z_C (m) of a point (m, T) for a camera row
    (fx, fy, cx, cy, R_TC row-major, p_TC, k1, k2, p1, p2, k3): ``CameraModel.project``."""
    q0, q1, q2 = px - row[13], py - row[14], pz - row[15]
    x = row[4] * q0 + row[7] * q1 + row[10] * q2
    y = row[5] * q0 + row[8] * q1 + row[11] * q2
    z = row[6] * q0 + row[9] * q1 + row[12] * q2
    zz = z if abs(z) > 1e-9 else 1e-9
    x, y = x / zz, y / zz
    k1, k2, p1, p2, k3 = row[16], row[17], row[18], row[19], row[20]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return row[0] * xd + row[2], row[1] * yd + row[3], z


@njit(cache=True)
def undistort_ideal(row, u, v):
    """Ideal (undistorted) pixel of a distorted pixel: OpenCV's iterative undistortPoints
    (fixed point, at most 30 iterations, stop below 1e-9 px reprojection error) for the
    five-coefficient model of a camera row (``project_distorted``)."""
    fx, fy, cx, cy = row[0], row[1], row[2], row[3]
    k1, k2, p1, p2, k3 = row[16], row[17], row[18], row[19], row[20]
    x0 = (u - cx) / fx
    y0 = (v - cy) / fy
    x, y = x0, y0
    for _ in range(30):
        r2 = x * x + y * y
        icdist = 1.0 / (1.0 + ((k3 * r2 + k2) * r2 + k1) * r2)
        if icdist < 0.0:
            x, y = x0, y0
            break
        dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        x = (x0 - dx) * icdist
        y = (y0 - dy) * icdist
        r2 = x * x + y * y
        cdist = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * cdist + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * cdist + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        if math.sqrt((xd * fx + cx - u) ** 2 + (yd * fy + cy - v) ** 2) < 1e-9:
            break
    return fx * x + cx, fy * y + cy


@njit(cache=True)
def triangulate_ideal(ul, vl, ur, vr, cams, iterations, p_out, J_out):
    """3-D point (m, T) of one pair of ideal pixels as ``triangulation.triangulate_pair``:
    midpoint of the viewing rays, then Gauss-Newton on the reprojection error. cams (2, >= 16):
    per camera fx, fy, cx, cy, R_TC (9, row-major), p_TC (3). Writes p_out (3,) and the stacked
    projection Jacobian J_out (4, 3); returns the RMS reprojection error (px)."""
    o = np.empty((2, 3))
    d = np.empty((2, 3))
    uvs = ((ul, vl), (ur, vr))
    for c in range(2):
        fx, fy, cx, cy = cams[c, 0], cams[c, 1], cams[c, 2], cams[c, 3]
        u, v = uvs[c]
        dc0, dc1 = (u - cx) / fx, (v - cy) / fy
        nrm = 0.0
        for i in range(3):
            d[c, i] = cams[c, 4 + 3 * i] * dc0 + cams[c, 5 + 3 * i] * dc1 + cams[c, 6 + 3 * i]
            nrm += d[c, i] ** 2
            o[c, i] = cams[c, 13 + i]
        nrm = math.sqrt(nrm)
        for i in range(3):
            d[c, i] /= nrm
    w0 = o[0] - o[1]
    b = d[0, 0] * d[1, 0] + d[0, 1] * d[1, 1] + d[0, 2] * d[1, 2]
    dd = d[0, 0] * w0[0] + d[0, 1] * w0[1] + d[0, 2] * w0[2]
    e = d[1, 0] * w0[0] + d[1, 1] * w0[1] + d[1, 2] * w0[2]
    den = max(1.0 - b * b, 1e-12)
    s = (b * e - dd) / den
    t = (e - b * dd) / den
    p = 0.5 * (o[0] + s * d[0] + o[1] + t * d[1])
    r = np.empty(4)
    for it in range(iterations + 1):
        for c in range(2):
            fx, fy, cx, cy = cams[c, 0], cams[c, 1], cams[c, 2], cams[c, 3]
            q0, q1, q2 = p[0] - cams[c, 13], p[1] - cams[c, 14], p[2] - cams[c, 15]
            # p_C = R_CT (p - p_TC) = R_TC^T (p - p_TC)
            x = cams[c, 4] * q0 + cams[c, 7] * q1 + cams[c, 10] * q2
            yy = cams[c, 5] * q0 + cams[c, 8] * q1 + cams[c, 11] * q2
            z = cams[c, 6] * q0 + cams[c, 9] * q1 + cams[c, 12] * q2
            u, v = uvs[c]
            r[2 * c] = u - (fx * x / z + cx)
            r[2 * c + 1] = v - (fy * yy / z + cy)
            # J = J_C R_CT, J_C = [[fx/z, 0, -fx x/z^2], [0, fy/z, -fy y/z^2]]
            for i in range(3):
                rc0, rc1, rc2 = cams[c, 4 + 3 * i], cams[c, 5 + 3 * i], cams[c, 6 + 3 * i]
                J_out[2 * c, i] = fx / z * rc0 - fx * x / (z * z) * rc2
                J_out[2 * c + 1, i] = fy / z * rc1 - fy * yy / (z * z) * rc2
        if it == iterations:
            break
        p = p + np.linalg.lstsq(J_out, r)[0]
    p_out[:] = p
    return math.sqrt((r[0] ** 2 + r[1] ** 2 + r[2] ** 2 + r[3] ** 2) / 4.0)


@njit(cache=True)
def triangulate_all(uv_l, uv_r, cams, iterations, vol, out):
    """Every (left, right) pair of distorted detections, undistorted and triangulated
    (``triangulate_ideal``). vol: volume min (3) and max (3), m in T. out (nl * nr, 14) per
    pair (row a * nr + b): ok (finite, inside the volume, in front of both cameras), RMS
    reprojection error (px), p (3), and the covariance factor (J^T J)^-1 (9, row-major)."""
    nl, nr = uv_l.shape[0], uv_r.shape[0]
    il = np.empty((nl, 2))
    ir = np.empty((nr, 2))
    for a in range(nl):
        il[a, 0], il[a, 1] = undistort_ideal(cams[0], uv_l[a, 0], uv_l[a, 1])
    for b in range(nr):
        ir[b, 0], ir[b, 1] = undistort_ideal(cams[1], uv_r[b, 0], uv_r[b, 1])
    p = np.empty(3)
    J = np.empty((4, 3))
    for a in range(nl):
        for b in range(nr):
            k = a * nr + b
            err = triangulate_ideal(il[a, 0], il[a, 1], ir[b, 0], ir[b, 1], cams, iterations, p, J)
            out[k, 1] = err
            out[k, 2:5] = p
            ok = np.isfinite(err) and np.all(np.isfinite(p))
            for i in range(3):
                ok = ok and vol[i] <= p[i] <= vol[3 + i]
            for c in range(2):
                q0, q1, q2 = p[0] - cams[c, 13], p[1] - cams[c, 14], p[2] - cams[c, 15]
                ok = ok and cams[c, 6] * q0 + cams[c, 9] * q1 + cams[c, 12] * q2 > 0.0
            out[k, 0] = 1.0 if ok else 0.0
            if ok:
                Ci = np.linalg.inv(J.T @ J)
                for i in range(3):
                    for j in range(3):
                        out[k, 5 + 3 * i + j] = Ci[i, j]


@njit(cache=True)
def roi_windows(x, w, P, dt, m, cams, widths, out):
    """Search windows (u, v, half) per camera for the frame dt (s) ahead
    (``BallTracker.predicted_rois``): the state advanced by ``step_with_bounce``, projected
    with distortion; half = px per m x (3 sigma + ball diameter) + 6 px, at most a quarter of
    the image width, sigma from the largest position and velocity variances. Returns False
    when the point is not in front of both cameras (z_C <= 0.1 m) or not finite."""
    s = np.empty(9)
    step_with_bounce(x[0], x[1], x[2], x[3], x[4], x[5], w[0], w[1], w[2], dt, m, s)
    vp = max(P[0, 0], P[1, 1], P[2, 2])
    vv = max(P[3, 3], P[4, 4], P[5, 5])
    sigma = math.sqrt(max(vp + dt * dt * vv, 0.0))
    for c in range(2):
        u, v, z = project_distorted(cams[c], s[0], s[1], s[2])
        if not (np.isfinite(z) and z > 0.1):
            return False
        half = min(cams[c, 0] / z * (3.0 * sigma + 2.0 * m[K_R]) + 6.0, 0.25 * widths[c])
        out[c, 0], out[c, 1], out[c, 2] = u, v, half
    return True
