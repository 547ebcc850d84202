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
    (``spin_kernels.spin_normal_fit``: the least squares by its normal equations; the tests
    compare it with ``fit_spin_reference`` in tests/estimation/references.py, the same fit in
    numpy)."""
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
