"""Stroke planning: a stroke request (hit point, action, hit time) to a checked joint trajectory.

One ``plan`` call:

1. racket target at the hit from the action (``ttdrake.physics.racket.racket_state_at_hit``):
   pose X_TR and linear velocity v_TR = (speed, 0, 0) in the table frame T;
2. IK for X_TR (closed form on the branch nearest the arm's configuration; Drake's
   InverseKinematics where the closed form has no solution inside the limits, or always with
   ``ik_polish``) and the hit joint velocity qd_hit = J^-1 V_TR, where V_TR may add a spin
   about the face normal of at most ``max_normal_spin`` (it changes neither the normal nor the
   face's normal velocity anywhere on the blade) chosen to spare the slow A2;
3. Ruckig (or KTO, ``PlannerConfig.trajectory_backend``) segments: current state ->
   (q_hit, qd_hit, 0) in exactly the time left until the hit,
   follow-through to rest, return to the ready pose;
4. checks on the 4 ms command grid (the samples the controller receives): joint position,
   velocity and acceleration limits, and collisions (arm, racket, pedestal, table, net, floor):
   SceneGraph's verdict on every sample, queried only where the conservative capsule bound of
   ``ttdrake.kinematics.collision`` cannot prove the sample clear.

Where the paper's blade roll (its gamma rule) fails any step, steps 1-4 are repeated with the
blade rolled about its face normal by each of ``PlannerConfig.roll_offsets_deg`` in turn, and the
first stroke that passes is taken (``StrokePlan.roll``). The roll moves the flange on a circle
about the blade centre, so the wrist, the arm's configuration and the time the hit needs change,
while the normal, the contact point and the racket velocity, and so the ball's bounce, do not.

A stroke that fails any step is rejected with a reason and no trajectory: the caller keeps the
previous (checked) trajectory or holds the arm. Re-planning with a refined hit prediction is the
same call with the arm's current commanded state as the start.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from ttdrake.kinematics.collision import CollisionScreen
from ttdrake.kinematics.ik import RacketIk, hit_joint_velocity_with_normal_spin
from ttdrake.kinematics.kto import KtoBackend
from ttdrake.kinematics.robot import (
    NUM_JOINTS,
    Q_MAX,
    Q_MIN,
    Q_READY,
    QD_MAX,
    QDD_MAX,
    RobotModel,
    build_robot_model,
)
from ttdrake.kinematics.trajectory import (
    JerkSpline,
    JointState,
    JointTrajectory,
    RuckigBackend,
    TrajectoryError,
    TrajectoryTooLong,
)
from ttdrake.physics.racket import ALPHA_RANGE, BETA_RANGE, SPEED_RANGE, racket_state_at_hit
from ttdrake.physics.table import BALL_RADIUS

CONTROL_PERIOD = 0.004  # s, the RSI interpolation cycle (IPO_FAST)


@dataclass(frozen=True)
class StrokeRequest:
    """What the policy asks for: the ball at the hit, the action, and when (table frame T)."""

    p_TBall: np.ndarray  # m, ball centre at the hit (on the hitting plane)
    v_TBall: np.ndarray  # m/s, incoming ball velocity at the hit (its y sets gamma)
    action: np.ndarray  # (alpha rad, beta rad, racket speed m/s along +x_T)
    t_hit: float  # s, hit time on the planner's clock

    def as_vector(self) -> np.ndarray:
        """[p_TBall(3), v_TBall(3), alpha, beta, speed, t_hit]: the StrokePlanner's input port."""
        return np.concatenate([self.p_TBall, self.v_TBall, self.action, [self.t_hit]]).astype(float)

    @staticmethod
    def from_vector(x: np.ndarray) -> StrokeRequest:
        """Inverse of ``as_vector``."""
        x = np.asarray(x, dtype=float)
        return StrokeRequest(x[0:3].copy(), x[3:6].copy(), x[6:9].copy(), float(x[9]))


STROKE_VECTOR_SIZE = 10


@dataclass(frozen=True)
class RacketTarget:
    """Racket state wanted at the hit: pose X_TR and spatial velocity V_TR = (w_TR, v_TR)."""

    X_TR: RigidTransform
    V_TR: np.ndarray  # (6,): rad/s then m/s, in T


def racket_target(request: StrokeRequest, roll: float = 0.0) -> RacketTarget:
    """Racket pose and spatial velocity at the hit for a request (the paper's action + gamma).

    ``roll`` (rad) turns the blade about its face normal on top of the paper's gamma rule. The
    normal, the blade centre and the racket velocity stay the same, and so does the bounce
    (``ttdrake.physics.racket``: the contact models act along the normal only).
    """
    p_TR, R_TR, v_TR = racket_state_at_hit(
        request.p_TBall, request.v_TBall, request.action, BALL_RADIUS
    )
    R = RotationMatrix(R_TR)
    if roll != 0.0:
        R = R.multiply(RotationMatrix.MakeXRotation(roll))
    X_TR = RigidTransform(R, p_TR)
    return RacketTarget(X_TR, np.concatenate([np.zeros(3), v_TR]))


@dataclass(frozen=True)
class PlannerConfig:
    """Stroke planner settings."""

    control_period: float = CONTROL_PERIOD  # s, command and check grid
    time_scale: float = 1.0  # (0, 1]: slows the whole stroke (first runs on a real robot: 0.1)
    timing_tolerance: float = 1e-6  # s, allowed lateness of the planned hit
    check_collisions: bool = True  # Drake collision queries on every command sample
    # Drake InverseKinematics after the closed form. The closed form is exact to round-off, so
    # by default Drake's solver runs only where it finds no solution inside the limits.
    ik_polish: bool = False
    follow_through: bool = True  # decelerate to rest after the hit (else stop planning there)
    return_to_ready: bool = True  # return to ``q_ready`` after the follow-through
    q_ready: tuple[float, ...] = tuple(Q_READY)  # rad
    # rad/s, largest spin about the face normal allowed at the hit (0: the racket does not
    # rotate at all); see ``hit_joint_velocity_with_normal_spin``.
    max_normal_spin: float = 3.0
    # Segment generator: "ruckig" (``RuckigBackend``, jerk-limited, time-optimal) or "kto"
    # (``ttdrake.kinematics.kto.KtoBackend``, Drake's KinematicTrajectoryOptimization);
    # benchmarks/trajectory_backends.py compares them.
    trajectory_backend: str = "ruckig"
    # deg, blade rolls about the face normal tried, in this order, after the paper's gamma
    # rule (roll 0) fails: the first one whose stroke passes every check is taken. A roll moves
    # the flange on a circle about the blade centre and so the wrist, the arm's configuration
    # and the time the hit needs, but not the ball's bounce (the normal, the contact point and
    # the racket velocity are unchanged). Only the blade-edge margin changes, by at most
    # BLADE_HALF_LENGTH - BLADE_HALF_WIDTH = 5 mm. () keeps the paper's roll only.
    roll_offsets_deg: tuple[float, ...] = (15.0, -15.0, 30.0, -30.0, 45.0, -45.0, 60.0, -60.0)

    def __post_init__(self):
        if not 0.0 < self.time_scale <= 1.0:
            raise ValueError(f"time_scale {self.time_scale} outside (0, 1]")
        if self.control_period <= 0.0:
            raise ValueError(f"control_period {self.control_period} s must be positive")
        rolls = np.asarray(self.roll_offsets_deg, dtype=float)
        if not np.all(np.isfinite(rolls)) or np.any(np.abs(rolls) > 180.0) or np.any(rolls == 0):
            raise ValueError(
                f"roll_offsets_deg {self.roll_offsets_deg}: each must be finite, nonzero "
                "(roll 0 is always tried first) and within [-180, 180] deg"
            )


@dataclass
class StrokePlan:
    """A planned stroke, or a rejection with its reason (``trajectory`` is None then)."""

    feasible: bool
    reason: str
    request: StrokeRequest
    trajectory: JointTrajectory | None = None
    target: RacketTarget | None = None
    q_hit: np.ndarray | None = None  # rad
    qd_hit: np.ndarray | None = None  # rad/s
    t_hit: float = float("nan")  # s, hit time on the (scaled) trajectory clock
    timings_ms: dict[str, float] = field(default_factory=dict)
    roll: float = 0.0  # rad, the blade roll about the normal added to the paper's gamma


class StrokePlanner:
    """Plans and checks strokes for one robot model (see the module docstring)."""

    def __init__(self, model: RobotModel | None = None, config: PlannerConfig | None = None):
        self.model = model if model is not None else build_robot_model()
        self.config = config if config is not None else PlannerConfig()
        self.ik = RacketIk(self.model)
        self.backend = _make_backend(self.config.trajectory_backend)
        self.screen = CollisionScreen(self.model)
        self.q_ready = np.asarray(self.config.q_ready, dtype=float)

    def plan(
        self,
        request: StrokeRequest,
        start: JointState,
        t_now: float,
        q_guess: np.ndarray | None = None,
    ) -> StrokePlan:
        """Plan from the arm state ``start`` at clock time ``t_now`` (s) to the request.

        ``q_guess`` (rad) warm-starts IK, typically the previous hit configuration.
        """
        cfg = self.config
        timings: dict[str, float] = {}
        t0 = time.perf_counter()

        def reject(reason: str, **kw) -> StrokePlan:
            timings["total"] = 1e3 * (time.perf_counter() - t0)
            return StrokePlan(False, reason, request, timings_ms=timings, **kw)

        alpha, beta, speed = (float(v) for v in request.action)
        if not (ALPHA_RANGE[0] - 1e-9 <= alpha <= ALPHA_RANGE[1] + 1e-9):
            return reject(f"alpha {np.rad2deg(alpha):.1f} deg outside [-20, 20] deg")
        if not (BETA_RANGE[0] - 1e-9 <= beta <= BETA_RANGE[1] + 1e-9):
            return reject(f"beta {np.rad2deg(beta):.1f} deg outside [-30, 30] deg")
        if not (SPEED_RANGE[0] - 1e-9 <= speed <= SPEED_RANGE[1] + 1e-9):
            return reject(f"racket speed {speed:.2f} m/s outside [0, 2] m/s")
        lead = (request.t_hit - t_now) * cfg.time_scale  # nominal (unscaled) time to the hit
        if lead <= 0.0:
            return reject(f"hit time already passed ({request.t_hit - t_now:.3f} s)")

        rolls = [0.0] + [float(np.deg2rad(r)) for r in cfg.roll_offsets_deg]
        first: StrokePlan | None = None
        for roll in rolls:
            plan = self._plan_with_roll(request, roll, start, t_now, q_guess, lead, timings)
            if plan.feasible:
                timings["total"] = 1e3 * (time.perf_counter() - t0)
                return plan
            first = plan if first is None else first
        if len(rolls) > 1:
            tried = ", ".join(f"{np.rad2deg(r):.0f}" for r in rolls[1:])
            first.reason += f" (and at every other blade roll tried: {tried} deg)"
        timings["total"] = 1e3 * (time.perf_counter() - t0)
        return first

    def _plan_with_roll(
        self,
        request: StrokeRequest,
        roll: float,
        start: JointState,
        t_now: float,
        q_guess: np.ndarray | None,
        lead: float,
        timings: dict[str, float],
    ) -> StrokePlan:
        """``plan`` for one blade roll about the normal (rad); accumulates ``timings`` (ms)."""
        cfg = self.config

        def reject(reason: str, **kw) -> StrokePlan:
            return StrokePlan(False, reason, request, timings_ms=timings, roll=roll, **kw)

        t0 = time.perf_counter()
        target = racket_target(request, roll)
        q_ref = start.q if q_guess is None else q_guess
        if roll == 0.0 or cfg.ik_polish:
            ik = self.ik.solve(target.X_TR, q_ref, cfg.ik_polish)
            q_hit, why = ik.q, "" if ik.success else ik.reason
        else:
            # Rolled blades: the closed form only (unless ``ik_polish``). It is complete (every
            # branch, every turn of A4 and A6), so Drake's solver would only spend its iteration
            # limit proving that there is no solution.
            q_hit = self.ik.closed_form(target.X_TR, q_ref)
            why = "" if q_hit is not None else "no closed-form solution inside the limits"
        t_ik = time.perf_counter()
        timings["ik"] = timings.get("ik", 0.0) + 1e3 * (t_ik - t0)
        if why:
            return reject(f"unreachable: {why}", target=target)
        n_T = target.X_TR.rotation().matrix()[:, 0]
        qd_hit, spin = hit_joint_velocity_with_normal_spin(
            self.model, q_hit, target.V_TR, n_T, cfg.max_normal_spin
        )
        target = RacketTarget(target.X_TR, np.concatenate([spin * n_T, target.V_TR[3:]]))
        over = np.abs(qd_hit) / QD_MAX
        if np.any(over > 0.98):
            j = int(np.argmax(over))
            return reject(
                f"hit velocity of A{j + 1} {qd_hit[j]:.2f} rad/s over its limit", target=target
            )

        try:
            segments = [
                self.backend.to_state(
                    start,
                    JointState(q_hit, qd_hit),
                    minimum_duration=lead,
                    max_duration=lead + cfg.timing_tolerance,
                )
            ]
        except TrajectoryTooLong as err:
            return reject(
                f"too late: the hit needs {err.duration:.3f} s, {lead:.3f} s left",
                target=target,
                q_hit=q_hit,
                qd_hit=qd_hit,
            )
        except TrajectoryError as err:
            return reject(f"no trajectory to the hit: {err}", target=target, q_hit=q_hit)
        # Each segment's exact position extrema, checked as soon as it exists (cheaper than
        # building the rest). Stricter than the 4 ms samples below: the arm may not leave its
        # range between two commands either.
        if why := _outside_limits(segments[0], "on the way to the hit"):
            return reject(why, target=target, q_hit=q_hit, qd_hit=qd_hit)
        try:
            if cfg.follow_through:
                segments.append(self.backend.to_rest(JointState(q_hit, qd_hit)))
                if why := _outside_limits(segments[-1], "in the follow-through"):
                    return reject(why, target=target, q_hit=q_hit, qd_hit=qd_hit)
                q_rest = segments[-1].end.q
                if cfg.return_to_ready:
                    segments.append(
                        self.backend.to_state(JointState(q_rest), JointState(self.q_ready))
                    )
        except TrajectoryError as err:
            return reject(f"no follow-through: {err}", target=target, q_hit=q_hit)
        trajectory = JointTrajectory(t_now, segments, cfg.time_scale)
        t_traj = time.perf_counter()
        timings["trajectory"] = timings.get("trajectory", 0.0) + 1e3 * (t_traj - t_ik)

        problem = self.check(trajectory)
        timings["checks"] = timings.get("checks", 0.0) + 1e3 * (time.perf_counter() - t_traj)
        if problem:
            return reject(problem, target=target, q_hit=q_hit, qd_hit=qd_hit)
        return StrokePlan(
            True,
            "",
            request,
            trajectory,
            target,
            q_hit,
            qd_hit,
            trajectory.segment_end_time(0),
            timings,
            roll,
        )

    def check(self, trajectory: JointTrajectory) -> str:
        """Empty if every 4 ms command sample is within limits and collision free, else why."""
        dt = self.config.control_period
        times = trajectory.t_start + dt * np.arange(
            int(np.ceil((trajectory.t_end - trajectory.t_start) / dt)) + 1
        )
        q, qd, qdd = trajectory.sample_many(times)
        for name, values, lo, hi in (
            ("position", q, Q_MIN, Q_MAX),
            ("velocity", qd, -QD_MAX, QD_MAX),
            ("acceleration", qdd, -QDD_MAX, QDD_MAX),
        ):
            bad = (values < lo - 1e-9) | (values > hi + 1e-9)
            if bad.any():
                k, j = np.argwhere(bad)[0]
                return f"{name} limit of A{j + 1} exceeded at t = {times[k]:.3f} s"
        # The commands as the controller interpolates them (linearly): their slopes must be
        # within the velocity limits too.
        slopes = np.abs(np.diff(q, axis=0)) / dt
        if np.any(slopes > QD_MAX):
            k, j = np.argwhere(slopes > QD_MAX)[0]
            return f"command step of A{j + 1} over its velocity limit at t = {times[k]:.3f} s"
        if self.config.check_collisions:
            return self._check_collisions(times, q)
        return ""

    def _check_collisions(self, times: np.ndarray, q: np.ndarray) -> str:
        """Collision check of every command sample: SceneGraph's verdict, asked only where the
        conservative bound of ``CollisionScreen`` cannot prove the sample clear."""
        for k in self.screen.suspects_along(q):
            if self.model.has_collisions(q[k]):
                names = self.model.colliding_pairs(q[k]) or ["(touching)"]
                return f"collision {names} at t = {times[k]:.3f} s"
        return ""


def _outside_limits(segment: JerkSpline, where: str) -> str:
    """Empty if the segment stays inside the position limits everywhere, else why."""
    lo, hi = segment.position_extrema()
    bad = (lo < Q_MIN - 1e-9) | (hi > Q_MAX + 1e-9)
    if not np.any(bad):
        return ""
    j = int(np.argmax(bad))
    value = lo[j] if lo[j] < Q_MIN[j] - 1e-9 else hi[j]
    return f"position limit of A{j + 1} exceeded {where} (it reaches {np.rad2deg(value):.1f} deg)"


def _make_backend(name: str) -> RuckigBackend | KtoBackend:
    """The trajectory backend named in ``PlannerConfig.trajectory_backend``."""
    if name == "ruckig":
        return RuckigBackend()
    if name == "kto":
        return KtoBackend()
    raise ValueError(f"unknown trajectory_backend {name!r} (use 'ruckig' or 'kto')")


def limit_violations(q: np.ndarray, dt: float) -> int:
    """Count samples of a command stream q (n, 6) outside the position limits or whose steps
    exceed the velocity limits (the stream as the controller interpolates it, linearly)."""
    pos = int(np.sum(np.any((q < Q_MIN - 1e-9) | (q > Q_MAX + 1e-9), axis=1)))
    vel = int(np.sum(np.any(np.abs(np.diff(q, axis=0)) / dt > QD_MAX, axis=1)))
    return pos + vel


__all__ = [
    "CONTROL_PERIOD",
    "NUM_JOINTS",
    "PlannerConfig",
    "RacketTarget",
    "STROKE_VECTOR_SIZE",
    "StrokePlan",
    "StrokePlanner",
    "StrokeRequest",
    "limit_violations",
    "racket_target",
    "QDD_MAX",
]
