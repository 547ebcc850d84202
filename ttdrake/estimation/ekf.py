"""Extended Kalman filter on the ball's position and velocity (frame T) with the drag + Magnus
flight model and the table bounce.

State x = (p_TB, v_TB) (m, m/s). The spin w (rad/s, T) is not a state: it comes from the Magnus
fit (``spin_fit``) and is fed to the model, with its covariance ``w_cov`` (``set_spin``; until
then zero spin with the prior spread ``spin_sigma``). Prediction integrates the model with RK4
over the frame interval, locating a table contact inside the step and applying the bounce model
as a velocity and spin reset; the covariance goes through the linearised flight
(``flight_kernels.transition``) and the bounce's velocity Jacobian, plus process noise.

Process noise (:meth:`BallEKF.process_noise`). The spin's error dw is an unmodelled acceleration
k_M (dw x v) = -k_M [v]x dw: white-acceleration noise of intensity
accel_sigma^2 I + k_M^2 [v]x W [v]x^T with W the spin covariance. With the spin unknown
(W = spin_sigma^2 I, 60 rad/s per axis) at 6 m/s that is 0.65 m/s^2 on each axis across the
velocity, where the fixed 0.15 m/s^2 alone made the gate reject good measurements after a bounce.
At a table contact the velocity gets bounce_velocity_sigma^2 I plus the spin's share G W G^T
with G = k/(1+k) r [e_z]x^T (0.48 m/s at 60 rad/s): the rolling contact's d v_out / d w, the
largest the impact law has (a sliding contact's is smaller).
The per-frame work runs in the compiled kernels of ``ekf_kernels``; the tests compare them with
a numpy formulation (``ekf_predict_reference``, ``ekf_update_reference`` in
tests/estimation/references.py).
Measurements are triangulated positions with their covariance; a Mahalanobis gate rejects
outliers (a second orange ball, a wrong stereo match).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ttdrake.estimation import ekf_kernels as ek
from ttdrake.estimation import flight_kernels as fk
from ttdrake.estimation.spin_fit import SPIN_PRIOR_SIGMA
from ttdrake.physics.bounce import REALISTIC, SHELL_INERTIA_FACTOR, BounceModel
from ttdrake.physics.flight import FlightParams
from ttdrake.physics.table import BALL_RADIUS

CHI2_3_999 = 16.27  # 99.9 % quantile of chi-square with 3 degrees of freedom


@dataclass(frozen=True)
class EkfConfig:
    # m/s^2 (intensity m^2/s^3), white-acceleration noise of the model error besides the spin's
    # (drag coefficient, air); the spin's share comes from the spin covariance (module docstring)
    accel_sigma: float = 0.15
    bounce_velocity_sigma: float = 0.08  # m/s, velocity noise added at a table contact
    spin_sigma: float = SPIN_PRIOR_SIGMA  # rad/s, per-axis spread of the spin before a fit
    measurement_floor: float = 0.0005  # m, added to each triangulated position's std
    gate_chi2: float = CHI2_3_999  # Mahalanobis gate on a position measurement
    init_velocity_sigma: float = 1.0  # m/s, initial velocity std


class BallEKF:
    """Position/velocity EKF; the object is small and copyable (Drake abstract state)."""

    def __init__(
        self,
        params: FlightParams | None = None,
        bounce: BounceModel = REALISTIC,
        cfg: EkfConfig | None = None,
    ) -> None:
        self.params = params or FlightParams()
        self.bounce = bounce
        self.cfg = cfg or EkfConfig()
        self.t = 0.0
        self.x = np.zeros(6)
        self.P = np.eye(6)
        self.w = np.zeros(3)
        self.w_cov = np.eye(3) * self.cfg.spin_sigma**2
        self.last_bounce_t: float | None = None
        self._m = fk.model_vector(self.params, self.bounce)

    def _arrays(self) -> None:
        """The kernels work in place on float64 contiguous arrays."""
        for name in ("x", "P", "w"):
            a = getattr(self, name)
            if a.dtype != np.float64 or not a.flags.c_contiguous or not a.flags.writeable:
                setattr(self, name, np.array(a, dtype=np.float64, order="C"))

    def initialize(self, t: float, p: np.ndarray, v: np.ndarray, cov_p: np.ndarray) -> None:
        self.t = float(t)
        self.x = np.concatenate([p, v]).astype(float)
        self.P = np.zeros((6, 6))
        self.P[:3, :3] = cov_p
        self.P[3:, 3:] = np.eye(3) * self.cfg.init_velocity_sigma**2
        self.w = np.zeros(3)
        self.w_cov = np.eye(3) * self.cfg.spin_sigma**2
        self.last_bounce_t = None

    def set_spin(self, w: np.ndarray, cov_w: np.ndarray) -> None:
        """The spin (rad/s, T) fed to the model from now on, and its covariance ((rad/s)^2)."""
        self.w = np.array(w, dtype=np.float64)
        self.w_cov = np.array(cov_w, dtype=np.float64).reshape(3, 3)

    def process_noise(self) -> tuple[np.ndarray, np.ndarray]:
        """(Qa, Qb): white-acceleration noise intensity (3x3, m^2/s^3) at the current velocity
        and spin covariance, and the velocity covariance added at a contact (3x3, m^2/s^2)."""
        v = self.x[3:]
        Vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
        km = self.params.k_magnus
        Qa = np.eye(3) * self.cfg.accel_sigma**2 + km**2 * Vx @ self.w_cov @ Vx.T
        k = SHELL_INERTIA_FACTOR
        G = k / (1.0 + k) * BALL_RADIUS * np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0, 0, 0]])
        Qb = np.eye(3) * self.cfg.bounce_velocity_sigma**2 + G @ self.w_cov @ G.T
        return 0.5 * (Qa + Qa.T), 0.5 * (Qb + Qb.T)

    def predict(self, t: float) -> bool:
        """Advance to time t (s). Returns True when a table contact happened in between."""
        dt = float(t) - self.t
        if dt <= 0.0:
            return False
        self._arrays()
        Qa, Qb = self.process_noise()
        tau = ek.ekf_predict_cov(self.x, self.P, self.w, dt, self._m, Qa, Qb)
        self.t = float(t)
        if tau >= 0.0:
            self.last_bounce_t = self.t - dt + tau
        return tau >= 0.0

    def innovation(self, p_meas: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Residual y (3,) and its covariance S (3x3) for a position measurement."""
        R = cov + np.eye(3) * self.cfg.measurement_floor**2
        return p_meas - self.x[:3], self.P[:3, :3] + R

    def mahalanobis2(self, p_meas: np.ndarray, cov: np.ndarray) -> float:
        """y^T S^-1 y; NaN (never inside a gate) when S is not positive definite."""
        self._arrays()
        return float(
            ek.ekf_mahalanobis2(self.x, self.P, p_meas, cov, self.cfg.measurement_floor**2)
        )

    def update(self, p_meas: np.ndarray, cov: np.ndarray) -> bool:
        """Position update; returns False (and leaves the state) if the result is not finite."""
        self._arrays()
        return bool(ek.ekf_update(self.x, self.P, p_meas, cov, self.cfg.measurement_floor**2))
