"""Ground-truth incoming balls for perception tests and benchmarks.

A ball is launched from behind the opponent's end towards the robot (x_T decreasing), flies
over the net, bounces once on the robot's half (located on z_T = BALL_RADIUS by the physics
engine's contact locator, then ``table_bounce``), and is followed until its centre crosses the
hitting plane x_T = HIT_PLANE_X (located the same way). The flight uses ``flight.rk4_step``
with steps of ``dt`` (1 ms); the state at any time is found by one more RK4 step from the knot
before it, so sampled states are as exact as the integrator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ttdrake.physics import engine
from ttdrake.physics.bounce import REALISTIC, BounceModel, table_bounce
from ttdrake.physics.flight import FlightParams, rk4_step
from ttdrake.physics.table import BALL_RADIUS, HIT_PLANE_X, NET_HEIGHT, NET_X, TableGeometry


@dataclass
class BallTrajectory:
    """Knots (t, p_TB, v_TB, w_B) of one flight, with the bounce and hit instants."""

    t: np.ndarray  # (N,) s
    p: np.ndarray  # (N, 3) m, ball centre in T
    v: np.ndarray  # (N, 3) m/s in T
    w: np.ndarray  # (N, 3) rad/s in T (constant between contacts)
    t_bounce: float  # s, table contact (nan if none)
    t_hit: float  # s, centre crosses x_T = HIT_PLANE_X
    params: FlightParams

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p_TB, v_TB, w_B) at time t (s), clamped to the trajectory's span."""
        t = float(np.clip(t, self.t[0], self.t[-1]))
        k = int(np.searchsorted(self.t, t, side="right") - 1)
        k = min(max(k, 0), len(self.t) - 1)
        if k + 1 < len(self.t) and self.t[k + 1] == self.t[k]:
            k += 1  # at a contact: use the post-contact knot
        dt = t - self.t[k]
        p, v = self.p[k], self.v[k]
        if dt > 0.0:
            p, v = rk4_step(p, v, self.w[k], dt, self.params)
        return np.asarray(p), np.asarray(v), self.w[k].copy()

    def hit_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.state(self.t_hit)


def _crossing(p, v, w, dt, params: FlightParams, p1, n: tuple, d: float):
    """(tau, p, v) where the step of length dt from (p, v, w), ending at ``p1``, crosses
    n . p = d: the physics engine's contact locator (``engine.locate_crossing``), the one the
    estimators use too."""
    g0 = float(np.dot(n, p)) - d
    tau, st = engine.locate_crossing(
        *p, *v, *w, dt, params.k_drag, params.k_magnus, params.gravity,
        *n, d, 0.0, 0.0, g0, float(np.dot(n, p1)) - d,
    )  # fmt: skip
    return tau, np.array(st[:3]), np.array(st[3:])


def simulate_flight(
    p0: np.ndarray,
    v0: np.ndarray,
    w0: np.ndarray,
    params: FlightParams,
    bounce: BounceModel = REALISTIC,
    dt: float = 1.0e-3,
    t_max: float = 2.0,
    x_end: float = HIT_PLANE_X,
) -> BallTrajectory:
    """Integrate from (p0, v0, w0) at t = 0 until x_T crosses ``x_end`` (or ``t_max``), with
    table bounces on the playing surface (decided at the located contact point, as the physics
    engine does). Contacts appear as two knots at the same time."""
    table = TableGeometry()
    ts, ps, vs, ws = (
        [0.0],
        [np.asarray(p0, float)],
        [np.asarray(v0, float)],
        [np.asarray(w0, float)],
    )
    t, p, v, w = 0.0, ps[0], vs[0], ws[0]
    t_bounce, t_hit = float("nan"), float("nan")
    while t < t_max:
        p1, v1 = rk4_step(p, v, w, dt, params)
        contact = None
        if p1[2] < BALL_RADIUS <= p[2] and v1[2] < 0.0:
            tau, pc, vc = _crossing(p, v, w, dt, params, p1, (0.0, 0.0, 1.0), BALL_RADIUS)
            # on the table where the ball meets the surface's plane, not where the step ends
            if table.on_table(pc[0], pc[1]):
                contact = (tau, pc, vc)
        if contact is not None:
            tau, pc, vc = contact
            ts.append(t + tau), ps.append(pc), vs.append(vc), ws.append(w)
            v_out, w_out = table_bounce(vc, w, bounce)
            t, p, v, w = t + tau, pc, np.asarray(v_out), np.asarray(w_out)
            ts.append(t), ps.append(p), vs.append(v), ws.append(w)
            if np.isnan(t_bounce):
                t_bounce = t
            continue
        if p1[0] < x_end <= p[0]:
            t_hit = t + _crossing(p, v, w, dt, params, p1, (1.0, 0.0, 0.0), x_end)[0]
        t, p, v = t + dt, p1, v1
        ts.append(t), ps.append(p), vs.append(v), ws.append(w)
        if not np.isnan(t_hit) or p[2] < -1.0:
            break
    return BallTrajectory(
        t=np.array(ts),
        p=np.array(ps),
        v=np.array(vs),
        w=np.array(ws),
        t_bounce=t_bounce,
        t_hit=t_hit,
        params=params,
    )


def sample_incoming(
    rng: np.random.Generator,
    params: FlightParams | None = None,
    bounce: BounceModel = REALISTIC,
    speed_range: tuple[float, float] = (4.0, 7.0),
    max_spin: float = 60.0,
    max_tries: int = 500,
) -> BallTrajectory:
    """An incoming ball (rejection-sampled): launched from x_T in [2.9, 3.1] m, speed in
    ``speed_range`` (m/s), spin |w| <= ``max_spin`` (rad/s, mostly top/back spin about y_T),
    clearing the net, bouncing once on the robot's half and reaching the hitting plane
    between 0.05 and 0.6 m above the surface."""
    params = params or FlightParams()
    for _ in range(max_tries):
        p0 = np.array([rng.uniform(2.9, 3.1), rng.uniform(-0.4, 0.4), rng.uniform(0.15, 0.4)])
        target = np.array([rng.uniform(0.25, 1.1), rng.uniform(-0.5, 0.5)])
        # Aim with a drag-free ballistic guess for the bounce point; the true flight (drag,
        # Magnus) lands elsewhere and the checks below decide.
        d_h = target - p0[:2]
        v_h = rng.uniform(*speed_range) * 0.9
        t_f = np.linalg.norm(d_h) / (0.85 * v_h)
        v_z = (0.5 * params.gravity * t_f**2 - (p0[2] - BALL_RADIUS)) / t_f
        v0 = np.array([*(v_h * d_h / np.linalg.norm(d_h)), v_z])
        if not speed_range[0] <= np.linalg.norm(v0) <= speed_range[1]:
            continue
        w0 = rng.normal(0.0, 1.0, 3) * np.array([0.3, 1.0, 0.5])
        w0 *= rng.uniform(0.0, max_spin) / max(np.linalg.norm(w0), 1e-9)
        traj = simulate_flight(p0, v0, w0, params, bounce)
        if np.isnan(traj.t_bounce) or np.isnan(traj.t_hit):
            continue
        p_b, _, _ = traj.state(traj.t_bounce)
        if not (0.1 < p_b[0] < NET_X - 0.1 and abs(p_b[1]) < 0.65):
            continue
        k_net = int(np.argmin(np.abs(traj.p[:, 0] - NET_X)))
        if traj.p[k_net, 2] < NET_HEIGHT + BALL_RADIUS + 0.02:
            continue
        if np.count_nonzero(np.diff(traj.t) == 0.0) > 1:
            continue  # more than one bounce
        p_h, _, _ = traj.hit_state()
        if not (0.05 < p_h[2] < 0.6 and abs(p_h[1]) < 0.8):
            continue
        return traj
    raise RuntimeError("sample_incoming: no valid trajectory found")
