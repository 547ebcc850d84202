"""Ball state at the robot's hitting plane x_T = HIT_PLANE_X, predicted from the current estimate.

The estimate (p, v, w and the 6x6 covariance of (p, v)) is integrated with the flight model and
the table bounce until the centre crosses the plane; the crossing is located inside the last
step by bisection. The covariance follows the linearised flight, then is mapped onto the plane:
a position error dx along x_T shifts the crossing time by dt = -dx / v_x, so the state on the
plane changes by -(dx / v_x) (v, a). The spin's own uncertainty is not propagated.

The flight and covariance run in one compiled kernel (``hit_kernels.hit_kernel``, about 0.1 ms per
prediction against 5 to 8 ms for the same computation in Python, ``predict_hit_reference`` in
tests/estimation/references.py, which the tests compare it with); a test checks the crossing
against the physics engine's (``simulate.fly_to_plane``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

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
    computation as ``predict_hit_reference`` in tests/estimation/references.py."""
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
