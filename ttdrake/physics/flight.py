"""Ball flight between contacts: drag + Magnus + gravity (Tebbe et al. 2021, eq. 1).

    dv/dt = -k_D |v| v + k_M (w x v) - g e_z,    dp/dt = v,    w constant in flight.

Integrated with the classic 4th-order Runge-Kutta method. These numpy functions are the
reference and the API for estimators; the batched, event-locating kernels in ``engine.py`` use
the same formulas compiled with numba.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ttdrake.physics.table import BALL_MASS

# Force constants (FACTS.md): K_D = 3.8e-4 kg/m and K_M = 4.86e-6 kg from the group's later public
# code (the Magnus value credited to Nakashima et al.); divided by the ball mass 2.7 g.
DEFAULT_K_DRAG = 3.8e-4 / BALL_MASS  # 1/m, = 0.1407
DEFAULT_K_MAGNUS = 4.86e-6 / BALL_MASS  # dimensionless (per rad), = 1.8e-3
GRAVITY = 9.81  # m/s^2


@dataclass
class FlightParams:
    """Constants of the flight ODE (per unit ball mass). A plain dataclass: scenarios load it
    (``controller.flight``); caches key on its values, not on the object. The defaults are read
    from the module constants when an instance is made, so the constants above are the one
    source every default FlightParams (the engine's, the estimators', the controller's) follows
    (tests/physics/test_single_source.py)."""

    # 1/m, drag: a = -k_drag |v| v
    k_drag: float = field(default_factory=lambda: DEFAULT_K_DRAG)
    # 1, Magnus: a = k_magnus (w x v) with w in rad/s
    k_magnus: float = field(default_factory=lambda: DEFAULT_K_MAGNUS)
    gravity: float = field(default_factory=lambda: GRAVITY)  # m/s^2, along -z_T

    def __post_init__(self) -> None:
        for name in ("k_drag", "k_magnus", "gravity"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0.0:
                raise ValueError(f"FlightParams.{name} must be finite and >= 0, got {value!r}")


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


def integrate(
    p: np.ndarray,
    v: np.ndarray,
    w: np.ndarray,
    duration: float,
    dt: float,
    params: FlightParams,
) -> tuple[np.ndarray, np.ndarray]:
    """Free flight (no contacts) over ``duration`` with steps of at most ``dt``.

    The last step is shortened so that exactly ``duration`` is covered.
    """
    if not (np.isfinite(duration) and duration >= 0.0):
        raise ValueError(f"duration must be finite and >= 0, got {duration!r}")
    if not (np.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be finite and > 0, got {dt!r}")
    n_full = int(np.floor(duration / dt + 1e-12))
    for _ in range(n_full):
        p, v = rk4_step(p, v, w, dt, params)
    rest = duration - n_full * dt
    if rest > 1e-15:
        p, v = rk4_step(p, v, w, rest, params)
    return np.asarray(p, dtype=float), np.asarray(v, dtype=float)
