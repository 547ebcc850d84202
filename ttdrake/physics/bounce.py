"""Bounce models: impulsive contacts applied as velocity resets at the contact instant.

One impact law serves the table, the floor, the net and the racket. In the frame of the contact
surface (velocity ``v_S``, unit normal ``n`` pointing towards the ball), with the ball's relative
velocity u = v - v_S and its normal part u_n = u . n < 0:

- normal:   u_n' = -e u_n                               (restitution e)
- slip of the contact point  s = u_t + w x (-r n)       (tangential)
- tangential impulse per unit mass P_t, limited by Coulomb friction |P_t| <= mu (1 + e) |u_n|:
  rolling (slip stops) needs P_t = -k/(1+k) s with the ball's inertia I = k m r^2 (k = 2/3, a thin
  shell); if that exceeds the friction cone the ball slides and P_t = -mu (1 + e) |u_n| s/|s|.
- u_t' = u_t + P_t,   w' = w - (n x P_t) / (k r).

This is the sliding / rolling switch of Nakashima et al. 2010 ("Modeling of rebound phenomenon of
a rigid ball with friction and elastic effects", ACC): their threshold 1 - 2.5 mu (1+e)|v_z|/|s|
is the same condition for k = 2/3.

With e = 1 and mu = 0 the law is the paper's: the table gives v_z' = -v_z and the racket gives
(v_b . n)' = 2 (v_r . n) - (v_b . n) with the tangential velocity and the spin unchanged.

The law is computed in one place, ``engine.impact_law`` (compiled with numba), which the engine's
flights, the estimators and ``impact`` / ``table_bounce`` here (the numpy-array API) all call.
The tests' independent numpy oracle is tests/physics/reference_physics.py.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ttdrake.physics import engine
from ttdrake.physics.table import BALL_RADIUS

SHELL_INERTIA_FACTOR = 2.0 / 3.0  # I = k m r^2 for a thin spherical shell
_UP, _STILL = np.array([0.0, 0.0, 1.0]), np.zeros(3)  # the table's normal and velocity


@dataclass(frozen=True)
class ContactParams:
    """Impact coefficients of one surface."""

    restitution: float  # normal coefficient of restitution e, 0..1
    friction: float  # Coulomb sliding friction mu, >= 0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.restitution) and 0.0 <= self.restitution <= 1.0):
            raise ValueError(f"restitution must be in [0, 1], got {self.restitution!r}")
        if not (np.isfinite(self.friction) and self.friction >= 0.0):
            raise ValueError(f"friction must be finite and >= 0, got {self.friction!r}")


@dataclass(frozen=True)
class BounceModel:
    """Contact coefficients for every surface the ball meets."""

    name: str
    table: ContactParams  # the playing surface (also used for the floor)
    racket: ContactParams  # the blade's rubber, relative to the moving racket
    net: ContactParams  # the net's mesh (soft: most energy absorbed)


# The paper's simulation: perfectly elastic table and racket, no friction (FACTS.md, "Bounces").
# The net is not in the paper; a ball that reaches it ends the episode, so its value only matters
# to a free-running BallFlight system.
PAPER = BounceModel(
    name="paper",
    table=ContactParams(restitution=1.0, friction=0.0),
    racket=ContactParams(restitution=1.0, friction=0.0),
    net=ContactParams(restitution=0.1, friction=0.0),
)

# Measured values (FACTS.md): table normal restitution 0.90 to 0.95 at 2 to 3 m/s, sliding friction
# 0.25 to 0.3 (Nakashima et al. 2010 use e = 0.93, mu = 0.25); racket restitution 0.69 to 0.77 for
# ordinary rubbers. The racket's friction is our choice (no published figure here): 0.4, a
# grippy rubber that rolls slow balls and lets fast ones slide. The net absorbs most of the energy:
# restitution 0.1 is our choice.
REALISTIC = BounceModel(
    name="realistic",
    table=ContactParams(restitution=0.93, friction=0.25),
    racket=ContactParams(restitution=0.73, friction=0.4),
    net=ContactParams(restitution=0.1, friction=0.0),
)

BOUNCE_MODELS = {m.name: m for m in (PAPER, REALISTIC)}


def bounce_model(name: str) -> BounceModel:
    """The named bounce model ("paper" or "realistic"); a clear error for any other name."""
    try:
        return BOUNCE_MODELS[name]
    except KeyError:
        raise ValueError(
            f"unknown bounce model {name!r}; choose one of {sorted(BOUNCE_MODELS)}"
        ) from None


def impact(
    v: np.ndarray,
    w: np.ndarray,
    n: np.ndarray,
    v_surface: np.ndarray,
    contact: ContactParams,
    radius: float = BALL_RADIUS,
) -> tuple[np.ndarray, np.ndarray]:
    """Ball velocity (m/s) and spin (rad/s) just after an impact (the law above).

    ``v``, ``w``, ``v_surface`` and the unit normal ``n`` (towards the ball) are (..., 3) arrays
    that broadcast together; both results have the broadcast shape. The ball must approach the
    surface: (v - v_surface) . n < 0, else ValueError.
    """
    shape, (V, W, N, VS) = engine.as_rows(v, w, n, v_surface)
    if np.any(np.sum((V - VS) * N, axis=1) >= 0.0):
        raise ValueError("impact: the ball does not approach the surface ((v - v_S) . n >= 0)")
    v_out, w_out = np.empty_like(V), np.empty_like(W)
    e, mu = float(contact.restitution), float(contact.friction)  # one compiled specialisation
    engine.impact_rows(V, W, N, VS, e, mu, SHELL_INERTIA_FACTOR, float(radius), v_out, w_out)
    return v_out.reshape(shape), w_out.reshape(shape)


def table_bounce(
    v: np.ndarray, w: np.ndarray, model: BounceModel, radius: float = BALL_RADIUS
) -> tuple[np.ndarray, np.ndarray]:
    """Bounce on the (static, horizontal) table: the impact law with n = +z_T."""
    return impact(v, w, _UP, _STILL, model.table, radius)
