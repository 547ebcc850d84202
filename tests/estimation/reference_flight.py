"""A test helper (not a test): the flight model of one ball on Python floats, the base of the
numpy references of the EKF's predict and of the hit prediction (``references``) that the
compiled kernels are compared with.

The formulas are those of ``ttdrake.physics.flight`` (drag + Magnus + gravity, classic RK4),
written out per ball on floats and 3-tuples (no numba); the contacts are the numpy impact law of
tests/physics/reference_physics.py, so that nothing here runs the compiled engine's physics
(``flight`` and ``bounce`` compute through it). ``test_estimation_chain`` ties these functions
to ``flight.rk4_step`` to round-off, ``test_bounce_at_table_lines`` the contact step to the
physics engine's.

Also the linearisation used by the EKF: the acceleration Jacobian and the state transition of
one step for the state x = (p_TB, v_TB) in frame T.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from ttdrake.physics import engine
from ttdrake.physics.bounce import BounceModel
from ttdrake.physics.flight import FlightParams
from ttdrake.physics.table import BALL_RADIUS, TABLE_LENGTH, TABLE_WIDTH

sys.path.insert(0, str(Path(__file__).parents[1] / "physics"))
from reference_physics import table_bounce  # noqa: E402  (a test helper, not a package)

Vec = tuple[float, float, float]


def accel(v: Vec, w: Vec, kd: float, km: float, g: float) -> Vec:
    """Acceleration (m/s^2, T) for velocity v (m/s) and spin w (rad/s)."""
    vx, vy, vz = v
    wx, wy, wz = w
    s = math.sqrt(vx * vx + vy * vy + vz * vz)
    return (
        -kd * s * vx + km * (wy * vz - wz * vy),
        -kd * s * vy + km * (wz * vx - wx * vz),
        -kd * s * vz + km * (wx * vy - wy * vx) - g,
    )


def rk4(p: Vec, v: Vec, w: Vec, dt: float, prm: FlightParams) -> tuple[Vec, Vec]:
    """One RK4 step of length dt (s); identical to ``flight.rk4_step`` for one ball."""
    kd, km, g = prm.k_drag, prm.k_magnus, prm.gravity
    a1 = accel(v, w, kd, km, g)
    v2 = (v[0] + 0.5 * dt * a1[0], v[1] + 0.5 * dt * a1[1], v[2] + 0.5 * dt * a1[2])
    a2 = accel(v2, w, kd, km, g)
    v3 = (v[0] + 0.5 * dt * a2[0], v[1] + 0.5 * dt * a2[1], v[2] + 0.5 * dt * a2[2])
    a3 = accel(v3, w, kd, km, g)
    v4 = (v[0] + dt * a3[0], v[1] + dt * a3[1], v[2] + dt * a3[2])
    a4 = accel(v4, w, kd, km, g)
    c = dt / 6.0
    p_next = tuple(p[i] + c * (v[i] + 2.0 * v2[i] + 2.0 * v3[i] + v4[i]) for i in range(3))
    v_next = tuple(v[i] + c * (a1[i] + 2.0 * a2[i] + 2.0 * a3[i] + a4[i]) for i in range(3))
    return p_next, v_next  # type: ignore[return-value]


def accel_jacobian(v: np.ndarray, w: np.ndarray, prm: FlightParams) -> np.ndarray:
    """d a / d v (3x3, 1/s): -k_D (|v| I + v v^T / |v|) + k_M [w]x."""
    s = max(float(np.linalg.norm(v)), 1e-9)
    wx, wy, wz = w
    W = np.array([[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]])
    return -prm.k_drag * (s * np.eye(3) + np.outer(v, v) / s) + prm.k_magnus * W


def transition(v: np.ndarray, w: np.ndarray, dt: float, prm: FlightParams) -> np.ndarray:
    """6x6 state transition of (p, v) over dt, third order in dt (A = [[0, I], [0, J]])."""
    J = accel_jacobian(v, w, prm)
    J2 = J @ J
    F = np.eye(6)
    F[:3, 3:] = dt * np.eye(3) + 0.5 * dt * dt * J + dt**3 / 6.0 * J2
    F[3:, 3:] = np.eye(3) + dt * J + 0.5 * dt * dt * J2
    return F


def on_table(x: float, y: float) -> bool:
    return 0.0 <= x <= TABLE_LENGTH and abs(y) <= TABLE_WIDTH / 2.0


def bounce_jacobian(v: np.ndarray, w: np.ndarray, model: BounceModel) -> np.ndarray:
    """d v_out / d v_in (3x3) of the table bounce, by central differences."""
    J = np.zeros((3, 3))
    h = 1e-4
    for i in range(3):
        dv = np.zeros(3)
        dv[i] = h
        vp, _ = table_bounce(v + dv, w, model)
        vm, _ = table_bounce(v - dv, w, model)
        J[:, i] = (vp - vm) / (2 * h)
    return J


def locate_crossing(
    p: Vec, v: Vec, w: Vec, dt: float, prm: FlightParams, g0: float, g1: float
) -> tuple[float, Vec, Vec]:
    """(tau, p, v) where the step crosses z = BALL_RADIUS: the physics engine's one contact
    locator (``engine.locate_crossing``; tested against the engine's own flights), called with
    Python floats, not rewritten here."""
    tau, st = engine.locate_crossing(
        *p, *v, *w, dt, prm.k_drag, prm.k_magnus, prm.gravity,
        0.0, 0.0, 1.0, BALL_RADIUS, 0.0, 0.0, g0, g1,
    )  # fmt: skip
    return float(tau), tuple(st[:3]), tuple(st[3:])


def step_with_bounce(
    p: Vec, v: Vec, w: Vec, dt: float, prm: FlightParams, model: BounceModel
) -> tuple[Vec, Vec, Vec, float | None]:
    """Advance dt (s); a table contact inside the step is located on z = BALL_RADIUS
    (:func:`locate_crossing`) and applied as a velocity/spin reset. Returns (p, v, w, tau) with
    tau the time of the contact from the step's start (None without contact).

    Whether the crossing is on the table is decided at the located contact point, as the physics
    engine does: the step's end point has moved on by up to the horizontal speed times dt (3 cm
    at 5 m/s and 150 fps, 20 cm at 25 fps), off the table for a ball landing near a line. A step
    that starts in contact (0 < z < r over the table, moving down) bounces at its start."""
    if 0.0 < p[2] < BALL_RADIUS and v[2] < 0.0 and on_table(p[0], p[1]):
        v_out, w_out = table_bounce(np.array(v, dtype=float), np.array(w, dtype=float), model)
        vb = (float(v_out[0]), float(v_out[1]), float(v_out[2]))
        wb = (float(w_out[0]), float(w_out[1]), float(w_out[2]))
        p2, v2 = rk4(p, vb, wb, dt, prm)
        return p2, v2, wb, 0.0
    p1, v1 = rk4(p, v, w, dt, prm)
    if not (p1[2] < BALL_RADIUS <= p[2] and v1[2] < 0.0):
        return p1, v1, w, None
    tau, pc, vc = locate_crossing(p, v, w, dt, prm, p[2] - BALL_RADIUS, p1[2] - BALL_RADIUS)
    if not on_table(pc[0], pc[1]):
        return p1, v1, w, None  # through the surface's plane beside the table: no contact
    v_out, w_out = table_bounce(np.array(vc), np.array(w), model)
    vb = (float(v_out[0]), float(v_out[1]), float(v_out[2]))
    wb = (float(w_out[0]), float(w_out[1]), float(w_out[2]))
    p2, v2 = rk4(pc, vb, wb, dt - tau, prm)
    return p2, v2, wb, tau
