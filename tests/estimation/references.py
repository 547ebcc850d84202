"""A test helper (not a test): numpy references of the estimation's compiled kernels.

Each function here is the computation of a library function whose per-frame work runs in a numba
kernel, written in numpy, cv2 and Python floats instead; the tests (``test_kernels`` and others)
compare the two to round-off. They live with the tests because only the tests use them:

- ``ekf_predict_reference`` / ``ekf_update_reference``: ``BallEKF.predict`` / ``BallEKF.update``
  (``ekf_kernels``), on the flight model of ``reference_flight``;
- ``fit_spin_reference``: ``spin_fit.fit_spin`` (``spin_kernels.spin_normal_fit``), the
  alternating least squares of ``spin_fit``'s module docstring;
- ``triangulate_reference``: ``triangulation.triangulate`` (``camera_kernels.triangulate_all``),
  with OpenCV's undistortion;
- ``refine_reference``: ``detection.refine`` (``detection_kernels.refine_blob``), with cv2's
  connected components;
- ``predict_hit_reference``: ``hit_prediction.predict_hit`` (``hit_kernels.hit_kernel``).
"""

from __future__ import annotations

import cv2
import numpy as np
import reference_flight as rf

from ttdrake.estimation.camera_model import CameraModel, StereoRig
from ttdrake.estimation.detection import Detection, DetectorConfig, _orange_mask_u8, hsv_window
from ttdrake.estimation.ekf import BallEKF
from ttdrake.estimation.hit_prediction import HitPrediction, _on_plane
from ttdrake.estimation.spin_fit import (
    SPIN_PRIOR_SIGMA,
    SpinFit,
    SpinFitConfig,
    residual_chi2_per_dof,
)
from ttdrake.estimation.triangulation import BallPoint, TriangulationConfig, triangulate_pair
from ttdrake.physics.bounce import REALISTIC, BounceModel
from ttdrake.physics.flight import FlightParams
from ttdrake.physics.table import HIT_PLANE_X


# ---- the detector's orange mask ----------------------------------------------------------------
def orange_mask(hsv: np.ndarray, cfg: DetectorConfig) -> np.ndarray:
    """Boolean orange mask of an HSV image (numpy reference of ``detection._orange_mask_u8``)."""
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    return ((h <= cfg.hue_max) | (h >= cfg.hue_min_wrap)) & (s >= cfg.sat_min) & (v >= cfg.val_min)


# ---- EKF (``ekf.BallEKF``) -----------------------------------------------------------------------


def ekf_predict_reference(ekf: BallEKF, t: float) -> bool:
    """``ekf.predict(t)`` with the numpy/float functions of ``reference_flight``: the same
    effect on the filter (x, P, w, t, last_bounce_t) and the same result."""
    dt = float(t) - ekf.t
    if dt <= 0.0:
        return False
    p = (float(ekf.x[0]), float(ekf.x[1]), float(ekf.x[2]))
    v = (float(ekf.x[3]), float(ekf.x[4]), float(ekf.x[5]))
    w = (float(ekf.w[0]), float(ekf.w[1]), float(ekf.w[2]))
    p1, v1, w1, tau = rf.step_with_bounce(p, v, w, dt, ekf.params, ekf.bounce)
    v0 = ekf.x[3:]
    if tau is None:
        F = rf.transition(0.5 * (v0 + np.array(v1)), ekf.w, dt, ekf.params)
    else:
        _, vc = rf.rk4(p, v, w, tau, ekf.params)
        F1 = rf.transition(np.array(vc), ekf.w, tau, ekf.params)
        B = np.eye(6)
        B[3:, 3:] = rf.bounce_jacobian(np.array(vc), ekf.w, ekf.bounce)
        F2 = rf.transition(np.array(v1), np.array(w1), dt - tau, ekf.params)
        F = F2 @ B @ F1
    Qa, Qb = ekf.process_noise()
    Q = np.zeros((6, 6))
    Q[:3, :3] = Qa * dt**3 / 3.0
    Q[:3, 3:] = Q[3:, :3] = Qa * dt**2 / 2.0
    Q[3:, 3:] = Qa * dt
    if tau is not None:
        Q[3:, 3:] += Qb
    ekf.P = F @ ekf.P @ F.T + Q
    ekf.P = 0.5 * (ekf.P + ekf.P.T)
    ekf.x = np.array([*p1, *v1])
    ekf.w = np.array(w1)
    ekf.t = float(t)
    if tau is not None:
        ekf.last_bounce_t = ekf.t - dt + tau
    return tau is not None


def ekf_update_reference(ekf: BallEKF, p_meas: np.ndarray, cov: np.ndarray) -> bool:
    """``ekf.update(p_meas, cov)`` in numpy: returns False (and leaves the state) if the result
    is not finite."""
    y, S = ekf.innovation(p_meas, cov)
    K = np.linalg.solve(S, ekf.P[:3, :]).T  # P H^T S^-1 (S symmetric)
    x = ekf.x + K @ y
    P = ekf.P - K @ ekf.P[:3, :]
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
        return False
    ekf.x, ekf.P = x, 0.5 * (P + P.T)
    return True


# ---- Spin fit (``spin_fit.fit_spin``) ------------------------------------------------------------


def fit_spin_reference(
    t: np.ndarray,
    y: np.ndarray,
    params: FlightParams,
    cfg: SpinFitConfig,
    w_prior: np.ndarray | None = None,
    prior_sigma: float = SPIN_PRIOR_SIGMA,
    along_sigma: float = 20.0,
) -> SpinFit | None:
    """Fit (p0, v0, w) to positions y (N, 3, m, T) at times t (N, s); None if too little data
    or the fit is not finite. ``prior_sigma`` / ``along_sigma`` (rad/s): prior spread of the
    spin and of its component along the mean velocity; reweighted by the residual as
    ``fit_spin``."""
    t = np.asarray(t, float)[-cfg.max_points :]
    y = np.asarray(y, float)[-cfg.max_points :]
    n = len(t)
    if n < cfg.min_points or t[-1] - t[0] < cfg.min_span_s:
        return None
    w_prior = np.zeros(3) if w_prior is None else np.asarray(w_prior, float)
    args = (t - t[0], y, params, cfg.iterations, w_prior, prior_sigma, along_sigma)
    fit = _reference_solve(*args, cfg.position_sigma)
    if fit is not None and cfg.noise_from_residuals:
        c = residual_chi2_per_dof(fit.rms_m, n, cfg.position_sigma)
        if c > 1.0:
            fit = _reference_solve(*args, cfg.position_sigma * np.sqrt(c))
            if fit is not None:
                fit = SpinFit(fit.w, fit.cov_w, fit.p0, fit.v0, fit.rms_m, float(np.sqrt(c)))
    return fit


def _cumtrapz(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Cumulative trapezoid integral along axis 0, starting at 0."""
    dt = np.diff(t)[:, None]
    out = np.zeros_like(y)
    out[1:] = np.cumsum(0.5 * dt * (y[1:] + y[:-1]), axis=0)
    return out


def _skew_stack(a: np.ndarray) -> np.ndarray:
    """[a]x for each row of a (N, 3) -> (N, 3, 3)."""
    z = np.zeros(len(a))
    return np.stack(
        [
            np.stack([z, -a[:, 2], a[:, 1]], -1),
            np.stack([a[:, 2], z, -a[:, 0]], -1),
            np.stack([-a[:, 1], a[:, 0], z], -1),
        ],
        1,
    )


def _reference_solve(
    tau: np.ndarray,
    y: np.ndarray,
    params: FlightParams,
    iterations: int,
    w_prior: np.ndarray,
    prior_sigma: float,
    along_sigma: float,
    sig: float,
) -> SpinFit | None:
    """The alternating least squares of :func:`fit_spin_reference` with position noise sig."""
    n = len(tau)
    # start: quadratic polynomial fit per axis
    V = np.stack([np.ones(n), tau, tau**2], 1)
    coef, *_ = np.linalg.lstsq(V, y, rcond=None)
    v_hist = coef[1] + 2.0 * tau[:, None] * coef[2]
    w = w_prior.copy()
    kd, km, g = params.k_drag, params.k_magnus, params.gravity
    sol = None
    for _ in range(iterations):
        speed = np.linalg.norm(v_hist, axis=1, keepdims=True)
        a_d = -kd * speed * v_hist
        a_d[:, 2] -= g
        D = _cumtrapz(_cumtrapz(a_d, tau), tau)  # (N, 3)
        V2 = _cumtrapz(_cumtrapz(v_hist, tau), tau)
        M = -km * _skew_stack(V2)  # (N, 3, 3): M_i w = k_M (w x V2_i)
        A = np.zeros((3 * n + 4, 9))
        b = np.zeros(3 * n + 4)
        eye = np.eye(3)
        A[: 3 * n, 0:3] = np.tile(eye, (n, 1))
        A[: 3 * n, 3:6] = (tau[:, None, None] * eye).reshape(3 * n, 3)
        A[: 3 * n, 6:9] = M.reshape(3 * n, 3)
        b[: 3 * n] = (y - D).reshape(3 * n)
        A[: 3 * n] /= sig
        b[: 3 * n] /= sig
        A[3 * n : 3 * n + 3, 6:9] = eye / prior_sigma
        b[3 * n : 3 * n + 3] = w_prior / prior_sigma
        v_mean = np.mean(v_hist, axis=0)
        e_v = v_mean / max(np.linalg.norm(v_mean), 1e-9)
        A[3 * n + 3, 6:9] = e_v / along_sigma
        b[3 * n + 3] = e_v @ w_prior / along_sigma
        N = A.T @ A
        try:
            sol = np.linalg.solve(N, A.T @ b)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(sol)):
            return None
        p0, v0, w = sol[0:3], sol[3:6], sol[6:9]
        a_m = km * np.cross(w, v_hist)
        v_hist = v0 + _cumtrapz(a_d + a_m, tau)
    assert sol is not None
    cov = np.linalg.inv(N)[6:9, 6:9]
    resid = (A[: 3 * n] @ sol - b[: 3 * n]) * sig
    return SpinFit(w=w, cov_w=cov, p0=p0, v0=v0, rms_m=float(np.sqrt(np.mean(resid**2))))


# ---- Triangulation (``triangulation.triangulate``) -----------------------------------------------


def _ideal_pixels(cam: CameraModel, uv: np.ndarray) -> np.ndarray:
    xy = cam.undistort_pixels(uv)
    return np.stack([cam.fx * xy[:, 0] + cam.cx, cam.fy * xy[:, 1] + cam.cy], 1)


def triangulate_reference(
    rig: StereoRig,
    left: list[Detection],
    right: list[Detection],
    cfg: TriangulationConfig,
) -> list[BallPoint]:
    """``triangulate`` with OpenCV's undistortion and numpy."""
    if not left or not right:
        return []
    il = _ideal_pixels(rig.left, np.array([d.uv for d in left]))
    ir = _ideal_pixels(rig.right, np.array([d.uv for d in right]))
    lo, hi = np.array(cfg.volume_min), np.array(cfg.volume_max)
    pairs = []
    for a in range(len(left)):
        for b in range(len(right)):
            p, err, J = triangulate_pair(rig, il[a], ir[b], cfg.gauss_newton_iterations)
            if not (np.all(np.isfinite(p)) and err <= cfg.max_reprojection_px):
                continue
            if np.any(p < lo) or np.any(p > hi):
                continue
            if any(cam.to_camera(p)[2] <= 0.0 for cam in rig.cameras):
                continue
            pairs.append((err, a, b, p, J))
    pairs.sort(key=lambda x: x[0])
    used_l, used_r, out = set(), set(), []
    for err, a, b, p, J in pairs:
        if a in used_l or b in used_r:
            continue
        used_l.add(a)
        used_r.add(b)
        cov = np.linalg.inv(J.T @ J) * cfg.pixel_sigma**2
        out.append(BallPoint(p, cov, err, left[a].uv, right[b].uv))
    return out


# ---- Detection (``detection.refine``) ------------------------------------------------------------

_KERNEL3 = np.ones((3, 3), np.uint8)


def refine_reference(
    image: np.ndarray, u: float, v: float, half: int, cfg: DetectorConfig
) -> Detection | None:
    """``refine`` with cv2 components and numpy weights: the blob nearest (u, v) within the
    window of half size ``half`` px, or None."""
    window = hsv_window(image, u, v, half)  # the window is the library's: the blob is the test
    if window is None:
        return None
    hsv, u0, v0 = window
    mask = _orange_mask_u8(hsv, cfg)
    if cv2.countNonZero(mask) < cfg.min_area_px:
        return None  # no blob can be large enough (most windows on noise end here)
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return None
    areas = stats[1:, cv2.CC_STAT_AREA].astype(float)
    ok = (areas >= cfg.min_area_px) & (areas <= cfg.max_area_px)
    fill = areas / (stats[1:, cv2.CC_STAT_WIDTH] * stats[1:, cv2.CC_STAT_HEIGHT])
    ok &= fill >= cfg.min_fill
    if not ok.any():
        return None
    d2 = np.sum((centroids[1:] - [u - u0, v - v0]) ** 2, axis=1)
    d2[~ok] = np.inf
    k = int(np.argmin(d2)) + 1
    x, y, w, h = (int(q) for q in stats[k, :4])
    # Soft-weighted centroid over the blob's box grown by 2 px (partly covered edge pixels).
    xa, ya = max(x - 2, 0), max(y - 2, 0)
    xb, yb = min(x + w + 2, mask.shape[1]), min(y + h + 2, mask.shape[0])
    sub = hsv[ya:yb, xa:xb]
    hue_ok = (sub[..., 0] <= cfg.hue_max) | (sub[..., 0] >= cfg.hue_min_wrap)
    weight = np.clip(
        (sub[..., 1].astype(np.float32) - (cfg.sat_min - 40)) / (cfg.sat_full - cfg.sat_min + 40),
        0.0,
        1.0,
    )
    weight *= hue_ok & (sub[..., 2] >= cfg.val_min)
    # keep only pixels connected to this blob (its label dilated by one pixel)
    near = cv2.dilate((labels[ya:yb, xa:xb] == k).astype(np.uint8), _KERNEL3)
    weight *= near
    total = float(weight.sum())
    if total <= 0.0:
        return None
    cols = weight.sum(axis=0, dtype=np.float64)
    rows = weight.sum(axis=1, dtype=np.float64)
    cu = float(cols @ np.arange(xa, xb)) / total + u0
    cv = float(rows @ np.arange(ya, yb)) / total + v0
    area = float(stats[k, cv2.CC_STAT_AREA])
    return Detection(u=cu, v=cv, area=area, radius=float(np.sqrt(area / np.pi)))


# ---- Hit prediction (``hit_prediction.predict_hit``) ---------------------------------------------


def predict_hit_reference(
    t: float,
    x: np.ndarray,
    P: np.ndarray,
    w: np.ndarray,
    params: FlightParams,
    bounce: BounceModel = REALISTIC,
    x_plane: float = HIT_PLANE_X,
    dt: float = 0.005,
    t_max: float = 1.5,
) -> HitPrediction:
    """Integrate (p, v) = x from time t (s) to the plane; invalid if it is not reached in t_max
    seconds while moving towards the robot."""
    p = (float(x[0]), float(x[1]), float(x[2]))
    v = (float(x[3]), float(x[4]), float(x[5]))
    ws = (float(w[0]), float(w[1]), float(w[2]))
    if not (np.all(np.isfinite(x)) and p[0] > x_plane and v[0] < -0.1):
        return HitPrediction(t_made=t)
    C = np.array(P, dtype=float)
    elapsed = 0.0
    while elapsed < t_max:
        p1, v1, w1, tau = rf.step_with_bounce(p, v, ws, dt, params, bounce)
        if p1[0] <= x_plane:
            lo, hi = 0.0, dt
            for _ in range(30):
                mid = 0.5 * (lo + hi)
                pm, _, _, _ = rf.step_with_bounce(p, v, ws, mid, params, bounce)
                lo, hi = (mid, hi) if pm[0] > x_plane else (lo, mid)
            h = 0.5 * (lo + hi)
            p1, v1, w1, tau = rf.step_with_bounce(p, v, ws, h, params, bounce)
            C = _propagate(C, v, v1, ws, w1, tau, h, params, bounce, p)
            return _on_plane(t, elapsed + h, p1, v1, w1, C, params)
        C = _propagate(C, v, v1, ws, w1, tau, dt, params, bounce, p)
        p, v, ws = p1, v1, w1
        elapsed += dt
        if p[2] < -1.0 or v[0] >= 0.0:
            break
    return HitPrediction(t_made=t)


def _propagate(C, v0, v1, w0, w1, tau, dt, params, bounce, p0) -> np.ndarray:
    if tau is None:
        F = rf.transition(0.5 * (np.array(v0) + np.array(v1)), np.array(w0), dt, params)
    else:
        _, vc = rf.rk4(p0, v0, w0, tau, params)
        B = np.eye(6)
        B[3:, 3:] = rf.bounce_jacobian(np.array(vc), np.array(w0), bounce)
        F = (
            rf.transition(np.array(v1), np.array(w1), dt - tau, params)
            @ B
            @ rf.transition(np.array(vc), np.array(w0), tau, params)
        )
    return F @ C @ F.T
