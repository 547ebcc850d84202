"""Ball flight between contacts: drag + Magnus + gravity (Tebbe et al. 2021, eq. 1).

    dv/dt = -k_D |v| v + k_M (w x v) - g e_z,    dp/dt = v,    w constant in flight.

Integrated with the classic 4th-order Runge-Kutta method. The formulas live in ``engine.py``
(``_accel``, ``rk4``, compiled with numba), the library's one copy, which the batched,
event-locating flights use too; ``acceleration`` and ``rk4_step`` here are the numpy-array API
over them (any broadcastable (..., 3) arrays, one compiled loop over the rows). The tests'
independent numpy oracle is tests/physics/reference_physics.py.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ttdrake.physics import engine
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
    """Ball acceleration (m/s^2, frame T) for velocities v (m/s) and spins w (rad/s), arrays
    (..., 3) that broadcast together; the result has the broadcast shape."""
    shape, (V, W) = engine.as_rows(v, w)
    a = np.empty_like(V)
    kd, km, g = float(params.k_drag), float(params.k_magnus), float(params.gravity)
    engine.accel_rows(V, W, kd, km, g, a)
    return a.reshape(shape)


def rk4_step(
    p: np.ndarray, v: np.ndarray, w: np.ndarray, dt: float, params: FlightParams
) -> tuple[np.ndarray, np.ndarray]:
    """One RK4 step of length dt (s) for positions p (m) and velocities v (m/s); the spin w
    (rad/s) is constant. p, v, w are (..., 3) arrays that broadcast together; both results have
    the broadcast shape."""
    shape, (P, V, W) = engine.as_rows(p, v, w)
    p_next, v_next = np.empty_like(P), np.empty_like(V)
    # floats: an int parameter (FlightParams(gravity=0)) would compile another specialisation
    kd, km, g = float(params.k_drag), float(params.k_magnus), float(params.gravity)
    engine.rk4_rows(P, V, W, float(dt), kd, km, g, p_next, v_next)
    return p_next.reshape(shape), v_next.reshape(shape)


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
