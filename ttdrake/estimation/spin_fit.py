"""Spin from the trajectory: least-squares fit of the Magnus term (Tebbe et al.'s approach).

Over a window of triangulated positions y_i at times t_i (no contact inside the window) the
flight model gives

    p(t) = p0 + v0 t + D(t) + M(t) w,
    D(t) = int_0^t int_0^s (-k_D |v(u)| v(u) - g e_z) du ds,
    M(t) w = k_M int_0^t int_0^s w x v(u) du ds = -k_M [V2(t)]x w,   V2 = int int v,

which is linear in (p0, v0, w) once the velocity history v(u) is fixed. The fit alternates:
velocity history from the current estimate -> linear least squares for (p0, v0, w) -> again
(a few iterations; a quadratic polynomial fit starts it). Only the spin component perpendicular
to the velocity acts on the flight; the component along it is held at the prior by a strong
penalty, and the whole spin is pulled towards a prior (zero, or the spin carried through a
bounce by the bounce model) with standard deviation ``prior_sigma`` (before any fit:
``SPIN_PRIOR_SIGMA``, from the scenarios' spins).

Honest uncertainty. Where the positions scatter about the fitted flight more than
``position_sigma`` says (noisier triangulation, or model error: an acceleration the flight model
does not explain), the fit would otherwise take its residual for spin and report a covariance
that is too small. The residual chi-square per degree of freedom, c = sum(r^2) / sigma^2 /
(3 N - 9), measures it: where c > 1 the fit is repeated with the position noise sigma sqrt(c).
That inflates the spin covariance by c where the data decide, and gives the prior its due
weight where they cannot tell, so that the estimate shrinks towards the prior instead of
following the noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ttdrake.estimation import flight_kernels as fk
from ttdrake.estimation import spin_kernels as sk
from ttdrake.physics.bounce import REALISTIC
from ttdrake.physics.flight import FlightParams

#: rad/s, per-axis spread of a ball's spin before it is measured: the largest per-axis RMS of
#: the scenarios' spins (the drives' topspin w_y in [-90, -20] rad/s: RMS 59; the recorded
#: rallies: 26, 54 and 23 rad/s about x_T, y_T and z_T)
SPIN_PRIOR_SIGMA = 60.0


@dataclass(frozen=True)
class SpinFitConfig:
    min_points: int = 12  # fewer positions: no fit
    min_span_s: float = 0.06  # s, shortest window fitted
    max_points: int = 90  # most recent positions used
    position_sigma: float = 0.002  # m, per-axis noise of a triangulated position (at least)
    iterations: int = 2
    # scale position_sigma by the residual's sqrt(chi-square per dof) where that is > 1
    noise_from_residuals: bool = True


@dataclass(frozen=True)
class SpinFit:
    w: np.ndarray  # (3,) rad/s in T
    cov_w: np.ndarray  # (3, 3) (rad/s)^2, from the least-squares normal matrix
    p0: np.ndarray  # (3,) m, fitted position at the first sample
    v0: np.ndarray  # (3,) m/s, fitted velocity at the first sample
    rms_m: float  # RMS residual (m)
    noise_scale: float = 1.0  # the fit's position noise over position_sigma (>= 1)


def residual_chi2_per_dof(rms_m: float, n: int, position_sigma: float) -> float:
    """Chi-square per degree of freedom of a fit of 9 unknowns to n positions (3 n coordinates)
    with RMS residual ``rms_m`` (m) and per-axis noise ``position_sigma`` (m)."""
    return 3 * n * (rms_m / position_sigma) ** 2 / max(3 * n - 9, 1)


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


def fit_spin(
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
    spin and of its component along the mean velocity. With ``cfg.noise_from_residuals`` the
    fit is reweighted by its residual (module docstring). Compiled
    (``spin_kernels.spin_normal_fit``, the normal equations of :func:`fit_spin_reference`'s
    least squares)."""
    t = np.asarray(t, float)[-cfg.max_points :]
    y = np.ascontiguousarray(np.asarray(y, float)[-cfg.max_points :])
    n = len(t)
    if n < cfg.min_points or t[-1] - t[0] < cfg.min_span_s or cfg.iterations < 1:
        return None
    w_prior = np.zeros(3) if w_prior is None else np.asarray(w_prior, float)
    tau = t - t[0]
    sol = np.empty(9)
    cov = np.empty((3, 3))

    def solve(sig: float) -> float:
        try:
            return sk.spin_normal_fit(
                tau,
                y,
                _model(params),
                sig,
                w_prior,
                float(prior_sigma),
                float(along_sigma),
                int(cfg.iterations),
                sol,
                cov,
            )
        except (np.linalg.LinAlgError, ZeroDivisionError):
            return -1.0

    rms = solve(cfg.position_sigma)
    scale = 1.0
    if rms >= 0.0 and cfg.noise_from_residuals:
        c = residual_chi2_per_dof(rms, n, cfg.position_sigma)
        if c > 1.0:
            scale = float(np.sqrt(c))
            rms = solve(cfg.position_sigma * scale)
    if rms < 0.0 or not (np.all(np.isfinite(sol)) and np.all(np.isfinite(cov))):
        return None
    return SpinFit(
        w=sol[6:9].copy(),
        cov_w=cov.copy(),
        p0=sol[0:3].copy(),
        v0=sol[3:6].copy(),
        rms_m=rms,
        noise_scale=scale,
    )


def _model(params: FlightParams) -> np.ndarray:
    key = (params.k_drag, params.k_magnus, params.gravity)
    m = _MODELS.get(key)
    if m is None:
        m = _MODELS[key] = fk.model_vector(params, REALISTIC)  # the fit uses flight terms only
    return m


_MODELS: dict[tuple[float, float, float], np.ndarray] = {}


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
    :func:`fit_spin`."""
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
