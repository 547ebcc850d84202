"""A test helper (not a test): the independent numpy oracle of the compiled engine's ball physics.

The library computes the flight ODE, its RK4 step and the impact law once, in
``ttdrake.physics.engine`` (numba); ``flight.acceleration`` / ``flight.rk4_step`` and
``bounce.impact`` / ``bounce.table_bounce`` are array APIs over that code. The functions here are
the same laws written again in plain numpy (the library's own implementation before the engine
became the one copy), sharing no code with the engine: ``test_physics_reference`` compares the
two to round-off, and ``tests/estimation/reference_flight`` builds on the bounce here so the
estimators' references stay independent of the engine. The laws: ``flight.py``'s and
``bounce.py``'s module docstrings.
"""

from __future__ import annotations

import numpy as np

from ttdrake.physics.bounce import SHELL_INERTIA_FACTOR, BounceModel, ContactParams
from ttdrake.physics.flight import FlightParams
from ttdrake.physics.table import BALL_RADIUS


def acceleration(v: np.ndarray, w: np.ndarray, params: FlightParams) -> np.ndarray:
    """Ball acceleration (..., 3) in frame T for velocities v and spins w (..., 3)."""
    v = np.asarray(v, dtype=float)
    w = np.asarray(w, dtype=float)
    speed = np.linalg.norm(v, axis=-1, keepdims=True)
    a = -params.k_drag * speed * v + params.k_magnus * np.cross(w, v)
    a[..., 2] -= params.gravity
    return a


def rk4_step(
    p: np.ndarray, v: np.ndarray, w: np.ndarray, dt: float, params: FlightParams
) -> tuple[np.ndarray, np.ndarray]:
    """One RK4 step of length dt (s) for positions p and velocities v (..., 3); w is constant."""
    p = np.asarray(p, dtype=float)
    v = np.asarray(v, dtype=float)
    k1v = acceleration(v, w, params)
    v2 = v + 0.5 * dt * k1v
    k2v = acceleration(v2, w, params)
    v3 = v + 0.5 * dt * k2v
    k3v = acceleration(v3, w, params)
    v4 = v + dt * k3v
    k4v = acceleration(v4, w, params)
    p_next = p + dt / 6.0 * (v + 2.0 * v2 + 2.0 * v3 + v4)
    v_next = v + dt / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    return p_next, v_next


def impact(
    v: np.ndarray,
    w: np.ndarray,
    n: np.ndarray,
    v_surface: np.ndarray,
    contact: ContactParams,
    radius: float = BALL_RADIUS,
) -> tuple[np.ndarray, np.ndarray]:
    """Ball velocity and spin just after an impact (the law of bounce.py, in numpy).

    ``v``, ``w``, ``v_surface`` and the unit normal ``n`` (towards the ball) are (..., 3). The
    ball must approach the surface: (v - v_surface) . n < 0.
    """
    v = np.asarray(v, dtype=float)
    w = np.asarray(w, dtype=float)
    n = np.asarray(n, dtype=float)
    u = v - np.asarray(v_surface, dtype=float)
    u_n = np.sum(u * n, axis=-1, keepdims=True)
    if np.any(u_n >= 0.0):
        raise ValueError("impact: the ball does not approach the surface ((v - v_S) . n >= 0)")
    e, mu, k = contact.restitution, contact.friction, SHELL_INERTIA_FACTOR
    u_t = u - u_n * n
    slip = u_t - radius * np.cross(w, n)
    slip_norm = np.linalg.norm(slip, axis=-1, keepdims=True)
    p_roll = -(k / (1.0 + k)) * slip
    p_max = mu * (1.0 + e) * np.abs(u_n)
    sliding = np.linalg.norm(p_roll, axis=-1, keepdims=True) > p_max
    safe_norm = np.where(slip_norm > 0.0, slip_norm, 1.0)
    p_t = np.where(sliding, -p_max * slip / safe_norm, p_roll)
    v_out = np.asarray(v_surface, dtype=float) + u_t + p_t - e * u_n * n
    w_out = w - np.cross(n, p_t) / (k * radius)
    return v_out, w_out


def table_bounce(
    v: np.ndarray, w: np.ndarray, model: BounceModel, radius: float = BALL_RADIUS
) -> tuple[np.ndarray, np.ndarray]:
    """Bounce on the (static, horizontal) table: the impact law with n = +z_T."""
    v = np.asarray(v, dtype=float)
    n = np.broadcast_to(np.array([0.0, 0.0, 1.0]), v.shape)
    return impact(v, w, n, np.zeros_like(v), model.table, radius)
