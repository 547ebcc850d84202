"""Compiled (numba) flight and table contact of one ball: the base of the other kernels.

The flight step and the impact law are the physics engine's own compiled ones (``engine.rk4``,
``engine.impact_law``: the formulas of ``ttdrake.physics.flight`` and ``ttdrake.physics.bounce``),
called with this module's model vector, the impact law with n = +z_T on a static table; the
table contact inside a step is located by the engine's own locator (``engine.locate_crossing``).
The tests tie them to round-off through the EKF and hit-prediction kernels, compared with their
numpy references (tests/estimation/references.py, built on the same step on Python floats in
tests/estimation/reference_flight.py), and the contact step to the physics engine's. Working on
plain floats and small preallocated arrays, one call replaces hundreds of numpy calls on
3-vectors:

- ``rk4`` / ``step_with_bounce``: one RK4 step; one step with a table contact located and applied;
- ``table_bounce`` / ``bounce_jacobian``: the impact law and its d v_out / d v_in;
- ``transition`` / ``step_transition``: the 6x6 transition of (p, v) over a step, around a contact
  too: the linearisation of the EKF's predict and of the hit prediction.

Parameters travel as one float vector (layout ``K_*``, built by :func:`model_vector`).

The kernels of ``ekf_kernels``, ``hit_kernels`` and ``camera_kernels`` call these, and every kernel
reads the ``K_*`` layout. numba's cache (``cache=True``) notices a change only in the file that
defines a kernel, not in a file it calls into; ``ttdrake`` therefore keys the cache folder on the
sources of every kernel module (``ttdrake.NUMBA_SOURCES``), so an edit here or in the engine's
``rk4`` / ``impact_law`` compiles every caller anew.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ttdrake.physics import engine
from ttdrake.physics.bounce import SHELL_INERTIA_FACTOR, BounceModel
from ttdrake.physics.flight import FlightParams
from ttdrake.physics.table import BALL_RADIUS, TABLE_LENGTH, TABLE_WIDTH

K_KD, K_KM, K_G, K_E, K_MU, K_K, K_R, K_TL, K_TW = range(9)
N_MODEL = 9


def model_vector(params: FlightParams, bounce: BounceModel) -> np.ndarray:
    """The kernels' model vector: flight parameters, table contact, ball radius, table size."""
    m = np.zeros(N_MODEL)
    m[K_KD], m[K_KM], m[K_G] = params.k_drag, params.k_magnus, params.gravity
    m[K_E], m[K_MU] = bounce.table.restitution, bounce.table.friction
    m[K_K], m[K_R] = SHELL_INERTIA_FACTOR, BALL_RADIUS
    m[K_TL], m[K_TW] = TABLE_LENGTH, TABLE_WIDTH
    return m


@njit(cache=True)
def rk4(px, py, pz, vx, vy, vz, wx, wy, wz, dt, m):
    """One RK4 step of length dt (s): the new (px, py, pz, vx, vy, vz) (``engine.rk4``, the
    compiled flight step of the physics, with this module's model vector)."""
    return engine.rk4(px, py, pz, vx, vy, vz, wx, wy, wz, dt, m[K_KD], m[K_KM], m[K_G])


@njit(cache=True)
def table_bounce(vx, vy, vz, wx, wy, wz, m):
    """The impact law (``engine.impact_law``, the compiled copy of ``bounce.impact``) on the
    static table, n = +z_T: (v', w')."""
    return engine.impact_law(
        vx, vy, vz, wx, wy, wz, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, m[K_E], m[K_MU], m[K_K], m[K_R]
    )


@njit(cache=True)
def step_with_bounce(px, py, pz, vx, vy, vz, wx, wy, wz, dt, m, out):
    """Advance dt (s) by one RK4 step, a table contact inside it located on z = r by the
    engine's locator (``engine.locate_crossing``) and applied as a velocity and spin reset
    (``step_with_bounce`` of tests/estimation/reference_flight.py on floats); out (9,) gets
    (p, v, w). Returns the contact time from the step's start, or -1.0 without a contact.
    Whether the crossing of z = r is on the table is decided at the located contact point, not
    at the step's end.

    A step that starts in contact (centre between the surface and z = r over the table, moving
    down: an estimate a measurement update left just below r) bounces at its start; otherwise
    the ball would fly through the table."""
    r = m[K_R]
    if 0.0 < pz < r and vz < 0.0 and 0.0 <= px <= m[K_TL] and abs(py) <= 0.5 * m[K_TW]:
        b = table_bounce(vx, vy, vz, wx, wy, wz, m)
        q = rk4(px, py, pz, b[0], b[1], b[2], b[3], b[4], b[5], dt, m)
        out[0], out[1], out[2], out[3], out[4], out[5] = q
        out[6], out[7], out[8] = b[3], b[4], b[5]
        return 0.0
    q = rk4(px, py, pz, vx, vy, vz, wx, wy, wz, dt, m)
    if not (q[2] < r <= pz and q[5] < 0.0):
        out[0], out[1], out[2], out[3], out[4], out[5] = q
        out[6], out[7], out[8] = wx, wy, wz
        return -1.0
    tau, c = engine.locate_crossing(
        px, py, pz, vx, vy, vz, wx, wy, wz, dt, m[K_KD], m[K_KM], m[K_G],
        0.0, 0.0, 1.0, r, 0.0, 0.0, pz - r, q[2] - r,
    )  # fmt: skip
    if not (0.0 <= c[0] <= m[K_TL] and abs(c[1]) <= 0.5 * m[K_TW]):
        # through the surface's plane beside the table: no contact
        out[0], out[1], out[2], out[3], out[4], out[5] = q
        out[6], out[7], out[8] = wx, wy, wz
        return -1.0
    b = table_bounce(c[3], c[4], c[5], wx, wy, wz, m)
    q = rk4(c[0], c[1], c[2], b[0], b[1], b[2], b[3], b[4], b[5], dt - tau, m)
    out[0], out[1], out[2], out[3], out[4], out[5] = q
    out[6], out[7], out[8] = b[3], b[4], b[5]
    return tau


@njit(cache=True)
def transition(vx, vy, vz, wx, wy, wz, dt, m, F):
    """6x6 state transition of (p, v) over dt into F, third order in dt (A = [[0, I], [0, J]],
    J = d a / d v; ``transition`` of tests/estimation/reference_flight.py in numpy)."""
    kd, km = m[K_KD], m[K_KM]
    s = max(math.sqrt(vx * vx + vy * vy + vz * vz), 1e-9)
    v = (vx, vy, vz)
    J = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            J[i, j] = -kd * (v[i] * v[j] / s)
        J[i, i] -= kd * s
    J[0, 1] -= km * wz
    J[0, 2] += km * wy
    J[1, 0] += km * wz
    J[1, 2] -= km * wx
    J[2, 0] -= km * wy
    J[2, 1] += km * wx
    J2 = J @ J
    a, b, c = 0.5 * dt * dt, dt**3 / 6.0, dt
    for i in range(6):
        for j in range(6):
            F[i, j] = 0.0
    for i in range(3):
        F[i, i] = 1.0
        for j in range(3):
            F[i, 3 + j] = a * J[i, j] + b * J2[i, j]
            F[3 + i, 3 + j] = c * J[i, j] + a * J2[i, j]
        F[i, 3 + i] += dt
        F[3 + i, 3 + i] += 1.0


@njit(cache=True)
def bounce_jacobian(vx, vy, vz, wx, wy, wz, m, B):
    """d v_out / d v_in of the table bounce by central differences (h = 1e-4) into B (3x3)."""
    h = 1e-4
    for i in range(3):
        dx = h if i == 0 else 0.0
        dy = h if i == 1 else 0.0
        dz = h if i == 2 else 0.0
        p = table_bounce(vx + dx, vy + dy, vz + dz, wx, wy, wz, m)
        q = table_bounce(vx - dx, vy - dy, vz - dz, wx, wy, wz, m)
        B[0, i] = (p[0] - q[0]) / (2 * h)
        B[1, i] = (p[1] - q[1]) / (2 * h)
        B[2, i] = (p[2] - q[2]) / (2 * h)


@njit(cache=True)
def step_transition(x0, w0, x1, w1, tau, dt, m, F):
    """The transition F of one ``step_with_bounce`` from (x0, w0) to (x1, w1) (as the EKF's
    predict and the hit prediction's propagation): linearised at the mid-step velocity, or
    F2 B F1 around a contact at tau."""
    if tau < 0.0:
        transition(
            0.5 * (x0[3] + x1[3]),
            0.5 * (x0[4] + x1[4]),
            0.5 * (x0[5] + x1[5]),
            w0[0],
            w0[1],
            w0[2],
            dt,
            m,
            F,
        )
        return
    c = rk4(x0[0], x0[1], x0[2], x0[3], x0[4], x0[5], w0[0], w0[1], w0[2], tau, m)
    F1 = np.empty((6, 6))
    transition(c[3], c[4], c[5], w0[0], w0[1], w0[2], tau, m, F1)
    Bv = np.empty((3, 3))
    bounce_jacobian(c[3], c[4], c[5], w0[0], w0[1], w0[2], m, Bv)
    F2 = np.empty((6, 6))
    transition(x1[3], x1[4], x1[5], w1[0], w1[1], w1[2], dt - tau, m, F2)
    BF1 = F1.copy()
    for j in range(6):
        for i in range(3):
            BF1[3 + i, j] = Bv[i, 0] * F1[3, j] + Bv[i, 1] * F1[4, j] + Bv[i, 2] * F1[5, j]
    F[:, :] = F2 @ BF1
