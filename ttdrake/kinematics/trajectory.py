"""Joint trajectories for a stroke: to the hit state at the hit time, follow-through, return.

Backend: Ruckig (the open successor of the Reflexxes library the paper used), jerk-limited and
time-synchronised. One call gives a trajectory from the arm's current state (q, qd, qdd) to a
target state; with ``minimum_duration`` set to the time left until the hit, all joints reach
(q_hit, qd_hit, qdd = 0) together exactly at the hit time, or Ruckig reports the shortest
duration that respects the limits, and the stroke is rejected as too late.

Ruckig's profiles are piecewise constant jerk. Right after a calculation each one is converted
into a ``JerkSpline`` (plain numpy: knot times and, per interval, the position, velocity,
acceleration and jerk at its start), which evaluates the same cubic pieces exactly and
vectorised; the Ruckig objects are released at once. No Ruckig object lives in a Drake context
or a module global (nanobind reports those as leaks at interpreter exit), and a trajectory copies
like any numpy data.

A ``JointTrajectory`` strings segments together on one clock (seconds, same clock as the hit
time) and can be slowed by ``time_scale`` (0 < s <= 1): q_s(t) = q(t0 + s (t - t0)), so every
velocity scales by s and every acceleration by s^2 while the path in joint space, and so in
Cartesian space, is unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Synchronization, Trajectory

from ttdrake.kinematics.robot import NUM_JOINTS, QD_MAX, QDD_MAX, QDDD_MAX

_KNOT_MERGE = 1e-10  # s, knots closer than this are one knot (Ruckig's zero-length phases)
_CONTINUITY_TOL = 1e-8  # rad, rad/s: mismatch at a knot that proves a missed phase boundary


@dataclass(frozen=True)
class JointState:
    """Joint angles (rad), velocities (rad/s) and accelerations (rad/s^2) at one instant."""

    q: np.ndarray
    qd: np.ndarray = field(default_factory=lambda: np.zeros(NUM_JOINTS))
    qdd: np.ndarray = field(default_factory=lambda: np.zeros(NUM_JOINTS))


def _advance(p, v, a, j, d):
    """(p, v, a) after d seconds of constant jerk j from (p, v, a); works elementwise."""
    return p + d * (v + d * (a / 2.0 + d * j / 6.0)), v + d * (a + d * j / 2.0), a + d * j


@dataclass(frozen=True)
class JerkSpline:
    """Piecewise constant-jerk joint motion on shared knots (plain numpy, exact cubics).

    On [knots[k], knots[k + 1]], with tau = t - knots[k]:
    q = p[k] + v[k] tau + a[k] tau^2 / 2 + j[k] tau^3 / 6 (rad), and its derivatives.
    Before 0 the spline holds its start; after the last knot it holds its end state at rest.
    """

    knots: np.ndarray  # (K + 1,) s from the segment's start, knots[0] = 0
    p: np.ndarray  # (K, 6) rad at each interval's start
    v: np.ndarray  # (K, 6) rad/s
    a: np.ndarray  # (K, 6) rad/s^2
    j: np.ndarray  # (K, 6) rad/s^3, constant over the interval
    end: JointState  # state at the last knot

    @property
    def duration(self) -> float:
        """Length (s)."""
        return float(self.knots[-1])

    def position_extrema(self) -> tuple[np.ndarray, np.ndarray]:
        """(q_min, q_max) of each joint over the whole segment, exact (rad): the ends of every
        cubic piece and the roots of its velocity v + a tau + j tau^2 / 2 inside the piece."""
        lo, hi = np.empty(self.p.shape[1]), np.empty(self.p.shape[1])
        _extrema(self.knots, self.p, self.v, self.a, self.j, self.end.q, lo, hi)
        return lo, hi

    def evaluate(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, qd, qdd) at times tau (s from the start, any order), each (len(tau), 6)."""
        tau = np.clip(np.asarray(tau, float), 0.0, self.duration)
        k = np.clip(np.searchsorted(self.knots, tau, side="right") - 1, 0, len(self.p) - 1)
        d = (tau - self.knots[k])[:, None]
        return _advance(self.p[k], self.v[k], self.a[k], self.j[k], d)


def hold_segment(q: np.ndarray, duration: float) -> JerkSpline:
    """A segment at rest at q (rad) for ``duration`` (s, >= 0): one interval whose velocity,
    acceleration and jerk are zero (the wind-up stroke's wait at its wind-up pose)."""
    if not (np.isfinite(duration) and duration >= 0.0):
        raise ValueError(f"hold duration {duration} s must be finite and >= 0")
    q = np.asarray(q, float).copy()
    zeros = np.zeros((1, q.shape[0]))
    return JerkSpline(
        np.array([0.0, float(duration)]),
        q[None, :].copy(),
        zeros,
        zeros.copy(),
        zeros.copy(),
        JointState(q),
    )


def _dof_phases(profile) -> tuple[list[float], list[tuple]]:
    """Phase start times and (p, v, a, j) at each phase start of one DOF's Ruckig profile."""
    starts, coeffs = [], []
    t = 0.0
    # Each attribute read of a Ruckig profile copies its list: read every list once.
    brake = profile.brake
    if brake.duration > 0.0:
        bt, bp, bv, ba, bj = brake.t, brake.p, brake.v, brake.a, brake.j
        for i in range(2):
            if bt[i] > 0.0:
                starts.append(t)
                coeffs.append((bp[i], bv[i], ba[i], bj[i]))
                t += bt[i]
    pt, pp, pv, pa, pj = profile.t, profile.p, profile.v, profile.a, profile.j
    for i in range(7):
        if pt[i] > 0.0:
            starts.append(t)
            coeffs.append((pp[i], pv[i], pa[i], pj[i]))
            t += pt[i]
    return starts, coeffs


def spline_from_ruckig(traj: Trajectory) -> JerkSpline:
    """Exact numpy copy of a calculated Ruckig trajectory (all its phases, every joint).

    Raises ``TrajectoryError`` if the profile uses a part this conversion does not read (the
    final acceleration sub-profile) or if the pieces do not join (a missed phase boundary).
    """
    duration = float(traj.duration)
    profiles = traj.profiles
    if len(profiles) != 1:
        raise TrajectoryError("Ruckig trajectory with intermediate waypoints is not supported")
    # The phases are gathered with plain Python (a handful per joint, where numpy's per-call
    # cost would dominate); the cubics are evaluated for every joint and interval at once.
    per_dof = []
    all_knots = [0.0, duration]
    for prof in profiles[0]:
        if prof.accel.duration > 0.0:
            raise TrajectoryError("Ruckig profile with a final acceleration phase")
        starts, coeffs = _dof_phases(prof)
        if starts:
            # Without time synchronisation a joint may finish before the others: from then on
            # it keeps its final state (Ruckig's own continuation: constant acceleration, here
            # zero at every target this planner sets).
            t_end = float(sum(prof.t)) + float(prof.brake.duration)
            if t_end < duration - _KNOT_MERGE:
                coeffs.append((*_advance(*coeffs[-1], t_end - starts[-1]), 0.0))
                starts.append(t_end)
        per_dof.append((starts, coeffs))
        all_knots.extend(starts)
    raw = sorted({min(max(t, 0.0), duration) for t in all_knots})
    knots = [raw[0]] + [b for a, b in zip(raw[:-1], raw[1:], strict=True) if b - a > _KNOT_MERGE]
    knots[-1] = duration
    if len(knots) < 2:  # zero-length trajectory: one empty interval at the end state
        knots = [0.0, 0.0]
    knots = np.asarray(knots)
    left = knots[:-1]
    n = len(per_dof)
    # One padded table of every joint's phases (a joint that holds still: one phase at its
    # final position), then every (joint, interval) pair in one compiled loop.
    width = max(max(len(st) for st, _ in per_dof), 1)
    S = np.full((n, width), np.inf)
    C = np.zeros((n, width, 4))
    for dof, (starts, c) in enumerate(per_dof):
        if starts:
            S[dof, : len(starts)] = starts
            C[dof, : len(starts)] = c
        else:
            S[dof, 0] = 0.0
            C[dof, 0, 0] = float(prof_position(profiles[0][dof]))
    P, V, A, J = (np.empty((len(left), n)) for _ in range(4))
    end_q, end_v, end_a = np.empty(n), np.empty(n), np.empty(n)
    _evaluate_table(S, C, left, duration, 0.5 * _KNOT_MERGE, P, V, A, J, end_q, end_v, end_a)
    spline = JerkSpline(knots, P, V, A, J, JointState(end_q, end_v, end_a))
    _check_continuity(spline, traj)
    return spline


def prof_position(profile) -> float:
    """Final position of a DOF profile (used for a joint with no phase at all)."""
    return float(profile.pf)


def _check_continuity(spline: JerkSpline, traj: Trajectory) -> None:
    """The cubic pieces must meet at every knot and end where Ruckig ends."""
    q_r, v_r, _ = traj.at_time(spline.duration)
    err = _knot_mismatch(
        spline.knots,
        spline.p,
        spline.v,
        spline.a,
        spline.j,
        spline.end.q,
        spline.end.qd,
        np.asarray(q_r, float),
        np.asarray(v_r, float),
    )
    if err > _CONTINUITY_TOL:
        raise TrajectoryError(f"Ruckig profile conversion mismatch {err:.2e}")


@dataclass
class JointTrajectory:
    """Segments (``JerkSpline``) laid end to end, starting at ``t_start`` (s), optionally slowed.

    After the last segment the trajectory holds its final position at rest. Plain numpy data:
    copies (Drake abstract state) are ordinary deep copies.
    """

    t_start: float
    segments: list[JerkSpline]
    time_scale: float = 1.0  # 0 < s <= 1 slows everything by 1/s without changing the path

    def __post_init__(self) -> None:
        if not 0.0 < self.time_scale <= 1.0:
            raise ValueError(f"time_scale must be in (0, 1], got {self.time_scale}")
        if not self.segments:
            raise ValueError("a JointTrajectory needs at least one segment")
        self._ends = np.cumsum([seg.duration for seg in self.segments])
        offsets = np.concatenate([[0.0], self._ends[:-1]])
        # One spline over all segments (knots on the nominal clock).
        self._knots = np.concatenate(
            [seg.knots[:-1] + off for seg, off in zip(self.segments, offsets, strict=True)]
        )
        self._p = np.vstack([seg.p for seg in self.segments])
        self._v = np.vstack([seg.v for seg in self.segments])
        self._a = np.vstack([seg.a for seg in self.segments])
        self._j = np.vstack([seg.j for seg in self.segments])
        self._q_end = np.asarray(self.segments[-1].end.q, float)

    @property
    def nominal_duration(self) -> float:
        """Duration at full speed (s)."""
        return float(self._ends[-1])

    @property
    def t_end(self) -> float:
        """Time (s) at which the last segment ends, on the scaled clock."""
        return self.t_start + self.nominal_duration / self.time_scale

    def segment_end_time(self, index: int) -> float:
        """Clock time (s) at which segment ``index`` ends (the hit, for segment 0)."""
        return self.t_start + float(self._ends[index]) / self.time_scale

    def sample(self, t: float) -> JointState:
        """State at clock time t (s); velocities and accelerations include the time scale."""
        q, qd, qdd = self.sample_many(np.array([t], float))
        return JointState(q[0], qd[0], qdd[0])

    def sample_many(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, qd, qdd) at clock times (any order), each shape (len(times), 6); scaled like
        ``sample`` (rest after the end)."""
        s = self.time_scale
        times = np.asarray(times, float)
        tau = np.clip((times - self.t_start) * s, 0.0, self.nominal_duration)
        k = np.clip(np.searchsorted(self._knots, tau, side="right") - 1, 0, len(self._p) - 1)
        d = (tau - self._knots[k])[:, None]
        p, v, a, j = self._p[k], self._v[k], self._a[k], self._j[k]
        q = p + d * (v + d * (a / 2.0 + d * j / 6.0))
        qd = s * (v + d * (a + d * j / 2.0))
        qdd = (s * s) * (a + d * j)
        after = times - self.t_start >= self.nominal_duration / s
        if after.any():
            q[after] = self._q_end
            qd[after] = 0.0
            qdd[after] = 0.0
        return q, qd, qdd

    def positions(self, times: np.ndarray) -> np.ndarray:
        """Joint angles (rad) at each clock time, shape (len(times), 6)."""
        return self.sample_many(times)[0]


# ---- compiled kernels (numba): the per-stroke work on a few dozen pieces, where numpy's
# per-call overhead would dominate -------------------------------------------------------------

_advance_compiled = njit(cache=True)(_advance)  # the same constant-jerk step, for the kernels


@njit(cache=True)
def _evaluate_table(S, C, left, duration, eps, P, V, A, J, end_q, end_v, end_a):
    """Fill P, V, A, J (len(left), n) and the end state from each joint's phase table: phase
    starts S (n, w; padded with inf) and their (p, v, a, j) C (n, w, 4)."""
    n, w = S.shape
    for dof in range(n):
        k = 0
        for i in range(left.shape[0]):
            t = left[i]
            while k + 1 < w and S[dof, k + 1] <= t + eps:
                k += 1
            p, v, a, j = C[dof, k, 0], C[dof, k, 1], C[dof, k, 2], C[dof, k, 3]
            P[i, dof], V[i, dof], A[i, dof] = _advance_compiled(p, v, a, j, t - S[dof, k])
            J[i, dof] = j
        last = 0
        while last + 1 < w and S[dof, last + 1] < np.inf:
            last += 1
        p, v, a, j = C[dof, last, 0], C[dof, last, 1], C[dof, last, 2], C[dof, last, 3]
        end_q[dof], end_v[dof], end_a[dof] = _advance_compiled(p, v, a, j, duration - S[dof, last])


@njit(cache=True)
def _knot_mismatch(knots, P, V, A, J, q_end, v_end, q_ref, v_ref) -> float:
    """Largest gap in position or velocity where consecutive pieces meet, at the end state,
    and between the end state and the reference (q_ref, v_ref)."""
    err = 0.0
    K, n = P.shape
    for k in range(K):
        d = knots[k + 1] - knots[k]
        for dof in range(n):
            q1, v1, _ = _advance_compiled(P[k, dof], V[k, dof], A[k, dof], J[k, dof], d)
            qn = P[k + 1, dof] if k + 1 < K else q_end[dof]
            vn = V[k + 1, dof] if k + 1 < K else v_end[dof]
            err = max(err, abs(q1 - qn), abs(v1 - vn))
    for dof in range(n):
        err = max(err, abs(q_end[dof] - q_ref[dof]), abs(v_end[dof] - v_ref[dof]))
    return err


@njit(cache=True)
def _extrema(knots, P, V, A, J, q_end, lo, hi):
    """Exact position range of each joint: piece ends and the velocity roots inside pieces."""
    K, n = P.shape
    for dof in range(n):
        lo[dof] = q_end[dof]
        hi[dof] = q_end[dof]
        for k in range(K):
            d = knots[k + 1] - knots[k]
            p, v, a, j = P[k, dof], V[k, dof], A[k, dof], J[k, dof]
            r1 = r2 = -1.0  # roots of the velocity (-1: none)
            if j != 0.0:
                disc = a * a - 2.0 * j * v
                if disc >= 0.0:
                    r1 = (-a + math.sqrt(disc)) / j
                    r2 = (-a - math.sqrt(disc)) / j
            elif a != 0.0:
                r1 = -v / a
            for tau in (0.0, d, r1, r2):
                if 0.0 <= tau <= d:
                    q = _advance_compiled(p, v, a, j, tau)[0]
                    lo[dof] = min(lo[dof], q)
                    hi[dof] = max(hi[dof], q)


class TrajectoryError(RuntimeError):
    """Ruckig could not produce a segment (bad input or limits it cannot satisfy)."""


class TrajectoryTooLong(TrajectoryError):
    """The shortest segment within the limits is longer than allowed (``duration``, s)."""

    def __init__(self, duration: float, max_duration: float):
        super().__init__(f"needs {duration:.3f} s, {max_duration:.3f} s allowed")
        self.duration = duration
        self.max_duration = max_duration


class RuckigBackend:
    """Jerk-limited time-synchronised segments with the KR6 limits (scaled by ``limit_scale``).

    Holds only numpy limits: each call builds its Ruckig objects, converts the result to a
    ``JerkSpline`` and lets them go (a few microseconds).
    """

    def __init__(
        self,
        qd_max: np.ndarray | None = None,
        qdd_max: np.ndarray | None = None,
        qddd_max: np.ndarray | None = None,
        limit_scale: float = 0.98,
    ) -> None:
        """``limit_scale`` plans slightly inside the limits, a margin for the 4 ms sampling.
        Limits left None are the KR6's."""
        self.qd_max = np.asarray(QD_MAX if qd_max is None else qd_max, float) * limit_scale
        self.qdd_max = np.asarray(QDD_MAX if qdd_max is None else qdd_max, float) * limit_scale
        qddd = QDDD_MAX if qddd_max is None else qddd_max
        self.qddd_max = np.asarray(qddd, float) * limit_scale

    def _input(self, start: JointState) -> InputParameter:
        inp = InputParameter(NUM_JOINTS)
        inp.current_position = np.asarray(start.q, float)
        inp.current_velocity = np.asarray(start.qd, float)
        inp.current_acceleration = np.asarray(start.qdd, float)
        inp.max_velocity = self.qd_max
        inp.max_acceleration = self.qdd_max
        inp.max_jerk = self.qddd_max
        return inp

    def _calculate(self, inp: InputParameter, max_duration: float | None = None) -> JerkSpline:
        otg = Ruckig(NUM_JOINTS)
        traj = Trajectory(NUM_JOINTS)
        result = otg.calculate(inp, traj)
        if result not in (Result.Working, Result.Finished):
            raise TrajectoryError(f"Ruckig: {result.name}")
        # Before the (costlier) copy into numpy: a planner rejects such a segment anyway.
        if max_duration is not None and traj.duration > max_duration:
            raise TrajectoryTooLong(float(traj.duration), max_duration)
        spline = spline_from_ruckig(traj)
        del otg, traj, inp
        return spline

    def to_state(
        self,
        start: JointState,
        target: JointState,
        minimum_duration: float = 0.0,
        max_duration: float | None = None,
    ) -> JerkSpline:
        """Time-optimal (or ``minimum_duration``-long, s) segment from start to target; raises
        ``TrajectoryTooLong`` if it needs more than ``max_duration`` (s)."""
        inp = self._input(start)
        inp.target_position = np.asarray(target.q, float)
        inp.target_velocity = np.asarray(target.qd, float)
        inp.target_acceleration = np.asarray(target.qdd, float)
        if minimum_duration > 0.0:
            inp.minimum_duration = float(minimum_duration)
        return self._calculate(inp, max_duration)

    def to_rest(self, start: JointState) -> JerkSpline:
        """Bring every joint to rest as fast as its own limits allow (velocity interface, not
        time-synchronised), the follow-through: each joint brakes over its shortest distance
        instead of stretching its braking to the slowest joint's (A2's) time."""
        inp = self._input(start)
        inp.control_interface = ControlInterface.Velocity
        inp.synchronization = Synchronization.No
        inp.target_velocity = np.zeros(NUM_JOINTS)
        inp.target_acceleration = np.zeros(NUM_JOINTS)
        return self._calculate(inp)


def stroke_tail(
    backend, q_hit: np.ndarray, qd_hit: np.ndarray, q_ready: np.ndarray | None
) -> list[JerkSpline]:
    """The segments after the hit state (q_hit, qd_hit): the follow-through to rest
    (``backend.to_rest``) and, unless ``q_ready`` is None, the return to rest at ``q_ready``
    (rad). A hit at rest (speed 0 and no spin) has nothing to brake (and Ruckig's velocity
    interface from rest trips the spline copy's continuity check): no follow-through then.
    Raises ``TrajectoryError`` where the backend finds no segment."""
    tail: list[JerkSpline] = []
    q_rest = np.asarray(q_hit, float)
    if np.any(np.asarray(qd_hit) != 0.0):
        tail.append(backend.to_rest(JointState(q_rest, np.asarray(qd_hit, float))))
        q_rest = tail[-1].end.q
    if q_ready is not None:
        tail.append(backend.to_state(JointState(q_rest), JointState(np.asarray(q_ready, float))))
    return tail


def command_samples(traj: JointTrajectory, t0: float, t1: float, dt: float) -> np.ndarray:
    """The joint commands a 4 ms (``dt``) controller would receive on [t0, t1], shape (n, 6).

    Sample k is the command for clock time t0 + k dt (the grid is anchored at t0).
    """
    n = int(np.floor((t1 - t0) / dt + 1e-9)) + 1
    return traj.positions(t0 + dt * np.arange(n))
