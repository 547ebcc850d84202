"""Ball state at the robot's hitting plane x_T = HIT_PLANE_X, predicted from the current estimate.

The estimate (p, v, w and the 6x6 covariance of (p, v)) is integrated with the flight model and
the table bounce until the centre crosses the plane; the crossing is located inside the last
step by bisection. The covariance follows the linearised flight, then is mapped onto the plane:
a position error dx along x_T shifts the crossing time by dt = -dx / v_x, so the state on the
plane changes by -(dx / v_x) (v, a). The spin's own uncertainty is not propagated.

The flight and covariance run in one compiled kernel (``hit_kernels.hit_kernel``, about 0.1 ms per
prediction against 5 to 8 ms for :func:`predict_hit_reference`, the same computation in Python);
a test checks the crossing against the physics engine's (``simulate.fly_to_plane``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ttdrake.estimation import flight_fast as ff
from ttdrake.estimation import flight_kernels as fk
from ttdrake.estimation import hit_kernels as hk
from ttdrake.physics.bounce import REALISTIC, BounceModel
from ttdrake.physics.flight import FlightParams, acceleration
from ttdrake.physics.table import HIT_PLANE_X


@dataclass(frozen=True)
class HitPrediction:
    """The predicted ball at the hitting plane (all zeros with valid=False when unknown)."""

    valid: bool = False
    t_hit: float = 0.0  # s, absolute time of the crossing
    p_TB: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m
    v_TB: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/s
    w_B: np.ndarray = field(default_factory=lambda: np.zeros(3))  # rad/s, in T
    cov: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))  # of (p, v) on the plane
    sigma_t: float = 0.0  # s, std of the crossing time
    t_made: float = 0.0  # s, time of the estimate the prediction was made from

    def as_vector(self) -> np.ndarray:
        """[valid, t_hit, p(3), v(3), w(3), sigma_t, std p(3), std v(3)]: 18 values, finite."""
        std = np.sqrt(np.clip(np.diag(self.cov), 0.0, None))
        out = np.concatenate(
            [[float(self.valid), self.t_hit], self.p_TB, self.v_TB, self.w_B, [self.sigma_t], std]
        )
        return np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)


def predict_hit(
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
    seconds while moving towards the robot. Compiled (``hit_kernels.hit_kernel``); the same
    computation as :func:`predict_hit_reference`."""
    x = np.asarray(x, dtype=float)
    if not (np.all(np.isfinite(x)) and x[0] > x_plane and x[3] < -0.1):
        return HitPrediction(t_made=t)
    # FlightParams is mutable (scenarios load it): key on its values, not on the object
    key = (params.k_drag, params.k_magnus, params.gravity, bounce)
    m = _MODELS.get(key)
    if m is None:
        m = _MODELS[key] = fk.model_vector(params, bounce)
    state = np.empty(9)
    C = np.empty((6, 6))
    elapsed = hk.hit_kernel(
        np.ascontiguousarray(x[:6]),
        np.ascontiguousarray(P, dtype=float),
        np.ascontiguousarray(w, dtype=float),
        m,
        float(x_plane),
        float(dt),
        float(t_max),
        state,
        C,
    )
    if elapsed < 0.0:
        return HitPrediction(t_made=t)
    return _on_plane(t, elapsed, state[:3], state[3:6], state[6:9], C, params)


_MODELS: dict[tuple[float, float, float, BounceModel], np.ndarray] = {}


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
        p1, v1, w1, tau = ff.step_with_bounce(p, v, ws, dt, params, bounce)
        if p1[0] <= x_plane:
            lo, hi = 0.0, dt
            for _ in range(30):
                mid = 0.5 * (lo + hi)
                pm, _, _, _ = ff.step_with_bounce(p, v, ws, mid, params, bounce)
                lo, hi = (mid, hi) if pm[0] > x_plane else (lo, mid)
            h = 0.5 * (lo + hi)
            p1, v1, w1, tau = ff.step_with_bounce(p, v, ws, h, params, bounce)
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
        F = ff.transition(0.5 * (np.array(v0) + np.array(v1)), np.array(w0), dt, params)
    else:
        _, vc = ff.rk4(p0, v0, w0, tau, params)
        B = np.eye(6)
        B[3:, 3:] = ff.bounce_jacobian(np.array(vc), np.array(w0), bounce)
        F = (
            ff.transition(np.array(v1), np.array(w1), dt - tau, params)
            @ B
            @ ff.transition(np.array(vc), np.array(w0), tau, params)
        )
    return F @ C @ F.T


def _on_plane(t, elapsed, p, v, w, C, params) -> HitPrediction:
    v_arr, w_arr = np.array(v), np.array(w)
    a = acceleration(v_arr, w_arr, params)
    G = np.eye(6)
    G[:, 0] -= np.concatenate([v_arr, a]) / v_arr[0]  # remove the along-x error via timing
    cov = G @ C @ G.T
    sigma_t = float(np.sqrt(max(C[0, 0], 0.0)) / abs(v_arr[0]))
    return HitPrediction(
        valid=True,
        t_hit=t + elapsed,
        p_TB=np.array(p),
        v_TB=v_arr,
        w_B=w_arr,
        cov=0.5 * (cov + cov.T),
        sigma_t=sigma_t,
        t_made=t,
    )
