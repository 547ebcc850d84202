"""Incoming balls as whole flights, for perception: the ball at any time, not only at the hit.

A scenario gives each ball's hitting state; the cameras and the tracker need the ball along its
whole way. ``fly_incoming`` flies one ball from a start state through the scene (the compiled
engine of ``physics.simulate``: table, net and floor contacts located inside the step) and
answers its state at any time; ``sample_incoming`` draws launches from behind the opponent's end
and keeps those the scenarios' legality rule (``legality.fly_to_hitting_plane``, no bounce on the
opponent's half) accepts. Frame T, SI units.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ttdrake.physics.bounce import REALISTIC
from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.flight import FlightParams
from ttdrake.physics.simulate import CONTACT_KINDS, fly_to_plane, sample_flight
from ttdrake.physics.table import BALL_RADIUS, HIT_PLANE_X
from ttdrake.scenarios.legality import HitWindow, fly_to_hitting_plane

# The perception draw's hitting window: the scenarios' heights, a wider |y_T| (the cameras
# should see balls the arm may not reach).
PERCEPTION_WINDOW = HitWindow(z_min=0.05, z_max=0.60, y_max=0.80)


def _incoming_physics() -> PhysicsConfig:
    """The default world of a perception flight: the realistic bounces (the tracker's model)."""
    return PhysicsConfig(bounce=REALISTIC)


@dataclass(frozen=True)
class BallTrajectory:
    """One ball flown from ``start`` at t = 0 until ``t_end``, with its first table contact and
    its crossing of the hitting plane. ``t``, ``p``, ``v``, ``w`` are knots on the engine's step
    grid (for plots and the span); ``state(t)`` flies the ball to any t exactly."""

    start: np.ndarray  # (9,) p_TB (m), v_TB (m/s), w_B (rad/s) at t = 0
    config: PhysicsConfig
    t_bounce: float  # s, first table contact (NaN if none)
    t_hit: float  # s, the centre crosses the hitting plane (NaN if it does not)
    contact_t: np.ndarray  # (K,) s, every contact (table, net, floor) in order
    contact_kind: tuple[str, ...]  # "table", "net" or "floor" per contact
    t: np.ndarray  # (N,) s, knot times from 0 to the span's end
    p: np.ndarray  # (N, 3) m
    v: np.ndarray  # (N, 3) m/s
    w: np.ndarray  # (N, 3) rad/s

    @property
    def t_first_contact(self) -> float:
        """s, the first contact of any kind (NaN if none)."""
        return float(self.contact_t[0]) if self.contact_t.size else float("nan")

    @property
    def params(self) -> FlightParams:
        """The flight constants the ball flies with."""
        return self.config.flight

    def states(self, times: Sequence[float] | np.ndarray) -> np.ndarray:
        """(M, 9) states at the times (s, clamped to the span; any order)."""
        times = np.clip(np.asarray(times, dtype=float).reshape(-1), self.t[0], self.t[-1])
        order = np.argsort(times, kind="stable")
        out = np.empty((times.size, 9))
        out[order] = sample_flight(self.start, times[order], self.config, CONTACT_KINDS).state
        return out

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p_TB, v_TB, w_B) at time t (s), clamped to the span. At a contact instant: the state
        just after it."""
        s = self.states([t])[0]
        return s[:3], s[3:6], s[6:9]

    def hit_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.state(self.t_hit)


def fly_incoming(
    start: np.ndarray,
    config: PhysicsConfig | None = None,
    t_max: float = 2.0,
    plane_x: float = HIT_PLANE_X,
) -> BallTrajectory:
    """Fly one ball from ``start`` (9,) at t = 0 until its centre crosses x_T = ``plane_x`` or
    ``t_max`` (s) passes; the knots stop at the crossing (or ``t_max``)."""
    config = config or _incoming_physics()
    start = np.asarray(start, dtype=float).reshape(9).copy()
    if not np.all(np.isfinite(start)):
        raise ValueError(f"fly_incoming: the start state must be finite, got {start}")
    arrival = fly_to_plane(start, plane_x, config, t_max=t_max)
    t_hit = float(arrival.time[0]) if arrival.arrived[0] else float("nan")
    t_end = t_hit if np.isfinite(t_hit) else float(t_max)
    grid = np.arange(0.0, t_end, config.step)
    knots = sample_flight(start, np.r_[grid, t_end], config, CONTACT_KINDS)
    table = knots.contacts_of("table")
    return BallTrajectory(
        start=start,
        config=config,
        t_bounce=float(table[0]) if table.size else float("nan"),
        t_hit=t_hit,
        contact_t=knots.contact_t,
        contact_kind=knots.contact_kind,
        t=knots.t,
        p=knots.p.copy(),
        v=knots.v.copy(),
        w=knots.w.copy(),
    )


def draw_launch(
    rng: np.random.Generator,
    gravity: float,
    speed_range: tuple[float, float] = (4.0, 7.0),
    max_spin: float = 60.0,
) -> np.ndarray | None:
    """One launch (9,) from x_T in [2.9, 3.1] m aimed at a bounce point on the robot's half, or
    None when its speed falls outside ``speed_range`` (m/s). Spin |w| <= ``max_spin`` (rad/s,
    mostly top/back spin about y_T)."""
    p0 = np.array([rng.uniform(2.9, 3.1), rng.uniform(-0.4, 0.4), rng.uniform(0.15, 0.4)])
    target = np.array([rng.uniform(0.25, 1.1), rng.uniform(-0.5, 0.5)])
    # Aimed with a drag-free ballistic guess for the bounce point; the true flight (drag,
    # Magnus) lands elsewhere and the legality rule decides.
    d_h = target - p0[:2]
    v_h = rng.uniform(*speed_range) * 0.9
    t_f = np.linalg.norm(d_h) / (0.85 * v_h)
    v_z = (0.5 * gravity * t_f**2 - (p0[2] - BALL_RADIUS)) / t_f
    v0 = np.array([*(v_h * d_h / np.linalg.norm(d_h)), v_z])
    if not speed_range[0] <= np.linalg.norm(v0) <= speed_range[1]:
        return None
    w0 = rng.normal(0.0, 1.0, 3) * np.array([0.3, 1.0, 0.5])
    w0 *= rng.uniform(0.0, max_spin) / max(np.linalg.norm(w0), 1e-9)
    return np.r_[p0, v0, w0]


def sample_incoming(
    rng: np.random.Generator,
    config: PhysicsConfig | None = None,
    speed_range: tuple[float, float] = (4.0, 7.0),
    max_spin: float = 60.0,
    window: HitWindow = PERCEPTION_WINDOW,
    max_tries: int = 500,
) -> BallTrajectory:
    """An incoming ball (rejection-sampled from ``draw_launch``) that the scenarios' legality
    rule accepts: over the net untouched, one bounce on the robot's half, inside ``window`` at
    the hitting plane. Default world: the realistic bounces."""
    config = config or _incoming_physics()
    for _ in range(max_tries):
        launch = draw_launch(rng, config.flight.gravity, speed_range, max_spin)
        if launch is None:
            continue
        if fly_to_hitting_plane(launch[None], 0, config, window).legal[0]:
            return fly_incoming(launch, config, plane_x=window.plane_x)
    raise RuntimeError(f"sample_incoming: no legal ball in {max_tries} draws")
