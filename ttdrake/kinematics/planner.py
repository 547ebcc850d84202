"""Stroke planning: a stroke request (hit point, action, hit time) to a checked joint trajectory.

One ``plan`` call:

1. racket target at the hit from the action (``ttdrake.physics.racket.racket_state_at_hit``):
   pose X_TR and linear velocity v_TR = (speed, 0, 0) in the table frame T;
2. IK for X_TR (closed form on the branch nearest the arm's configuration; Drake's
   InverseKinematics where the closed form has no solution inside the limits, or always with
   ``ik_polish``) and the hit joint velocity qd_hit = J^-1 V_TR, where V_TR may add a spin
   about the face normal of at most ``max_normal_spin`` (it changes neither the normal nor the
   face's normal velocity anywhere on the blade) chosen to spare the slow A2;
3. segments (Ruckig, or KTO: ``PlannerConfig.trajectory_backend``) from the current state to
   (q_hit, qd_hit, 0) in exactly the time left: a wind-up stroke (``ttdrake.kinematics.wind_up``:
   time-optimal to rest at a wind-up pose, a hold, a swing of fixed length) or, where it does not
   fit the time left or fails a check, one segment; then the follow-through to rest and the
   return to the ready pose;
4. checks on the 4 ms command grid (the samples the controller receives): joint position,
   velocity and acceleration limits, the RSI correction window, and collisions (arm, racket,
   pedestal, table, net, floor): SceneGraph's verdict on every sample, queried only where the
   conservative capsule bound of ``ttdrake.kinematics.collision`` cannot prove the sample clear.

The RSI correction window (FACTS.md, "KUKA RSI"): the controller accepts axis corrections only
within +-``PlannerConfig.rsi_window_rad`` (90 deg) of the pose RSI started from
(``PlannerConfig.rsi_start``, the ready pose: the KRL program moves there before RSI_ON), and its
monitor ends RSI beyond it; the PC-side guard clamps to it. So it is a planning constraint like
the joint limits: the hit configuration, every segment's exact position extrema (the arm may not
leave the window between two commands either) and every 4 ms command must stay inside it.

Where the paper's blade roll (its gamma rule) fails any step, steps 1-4 are repeated with the
blade rolled about its face normal by each of ``PlannerConfig.roll_offsets_deg`` in turn, and the
first stroke that passes is taken (``StrokePlan.roll``). The roll moves the flange on a circle
about the blade centre, so the wrist, the arm's configuration and the time the hit needs change,
while the normal, the contact point and the racket velocity, and so the ball's bounce, do not.
So the search tries the wind-up at every roll before the single segment at every roll (the
search without the wind-up: nothing it plans is lost).

``screen_hit`` runs the steps up to the hit only (IK, hit velocity, the segments to the hit and
their extrema, over the same rolls and strokes): a necessary condition for a plan, and cheaper, for
searches over actions (``ttdrake.kinematics.executable``). The planner remembers its last IK
solutions: the pose does not depend on the racket speed, so such a search solves each pose once.

A stroke that fails any step is rejected with a reason and no trajectory: the caller keeps the
previous (checked) trajectory or holds the arm. Re-planning with a refined hit prediction is the
same call with the arm's current commanded state as the start: from the approach or the hold of
a wind-up stroke, a new wind-up where it fits, else one segment from there.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from ttdrake.kinematics.collision import CollisionScreen
from ttdrake.kinematics.ik import RacketIk, hit_joint_velocity_with_normal_spin
from ttdrake.kinematics.kto import KtoBackend
from ttdrake.kinematics.planner_config import CONTROL_PERIOD, PlannerConfig
from ttdrake.kinematics.robot import (
    NUM_JOINTS,
    Q_MAX,
    Q_MIN,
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
    stroke_tail,
)
from ttdrake.kinematics.wind_up import segments_to_hit
from ttdrake.physics.racket import ALPHA_RANGE, BETA_RANGE, SPEED_RANGE, racket_state_at_hit
from ttdrake.physics.table import BALL_RADIUS

_IK_CACHE_SIZE = 128  # (pose, reference) IK results a planner remembers
# s, the lead from which the wind-up is tried at every roll first (below: late re-plans, where
# that cost 4-5 ms a plan and changed no verdict measured)
_WIND_UP_AT_EVERY_ROLL_LEAD_S = 0.4


@dataclass(frozen=True)
class StrokeRequest:
    """What the policy asks for: the ball at the hit, the action, and when (table frame T)."""

    p_TB: np.ndarray  # m, ball centre at the hit (on the hitting plane)
    v_TB: np.ndarray  # m/s, incoming ball velocity at the hit (its y sets gamma)
    action: np.ndarray  # (alpha rad, beta rad, racket speed m/s along +x_T)
    t_hit: float  # s, hit time on the planner's clock

    def as_vector(self) -> np.ndarray:
        """[p_TB(3), v_TB(3), alpha, beta, speed, t_hit]: the StrokePlanner's input port."""
        return np.concatenate([self.p_TB, self.v_TB, self.action, [self.t_hit]]).astype(float)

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
    p_TR, R_TR, v_TR = racket_state_at_hit(request.p_TB, request.v_TB, request.action, BALL_RADIUS)
    R = RotationMatrix(R_TR)
    if roll != 0.0:
        R = R.multiply(RotationMatrix.MakeXRotation(roll))
    X_TR = RigidTransform(R, p_TR)
    return RacketTarget(X_TR, np.concatenate([np.zeros(3), v_TR]))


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
    # A rejection that no racket speed can change: at every roll tried, the pose had no IK
    # solution or its hit configuration left the RSI window (the pose and the configuration
    # depend on alpha, beta, the ball and the IK reference only, not on the speed).
    pose_rejected: bool = False
    # A wind-up stroke (``PlannerConfig.wind_up``): its wind-up pose (rad; None for the single
    # segment), when the arm gets there at rest and when the swing starts (s, on the clock).
    q_wind: np.ndarray | None = None
    t_wind: float = float("nan")
    t_swing: float = float("nan")
    wind_up_reason: str = ""  # why the stroke is not a wind-up ("" if it is, "disabled")


@dataclass(frozen=True)
class HitScreen:
    """``StrokePlanner.screen_hit``'s verdict on the part of a stroke up to the hit."""

    passed: bool
    reason: str  # empty when passed
    pose_rejected: bool  # see ``StrokePlan.pose_rejected``


class StrokePlanner:
    """Plans and checks strokes for one robot model (see the module docstring)."""

    def __init__(self, model: RobotModel | None = None, config: PlannerConfig | None = None):
        self.model = model if model is not None else build_robot_model()
        self.config = config if config is not None else PlannerConfig()
        self.ik = RacketIk(self.model)
        self.backend = _make_backend(self.config.trajectory_backend)
        self.screen = CollisionScreen(self.model)
        self.q_ready = np.asarray(self.config.q_ready, dtype=float)
        # The RSI correction window's centre (rad), or None; an attribute like ``q_ready`` so
        # that a scan of ready poses can move both (RSI starts at the ready pose).
        self.rsi_start = (
            None if self.config.rsi_start is None else np.asarray(self.config.rsi_start, float)
        )
        self._ik_cache: dict[tuple, tuple[np.ndarray | None, str]] = {}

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
        return self._search(request, start, t_now, q_guess, hit_only=False)

    def screen_hit(
        self,
        request: StrokeRequest,
        start: JointState,
        t_now: float,
        q_guess: np.ndarray | None = None,
    ) -> HitScreen:
        """The part of ``plan`` up to the hit, over the same roll search: passed if some roll
        passes the action bounds, IK, the hit velocity, the segment to the hit in the time left
        and that segment's position extrema (joint limits, RSI window), else the reason.

        A necessary condition (``plan`` feasible implies ``screen_hit`` empty: the same steps in
        the same order), not a sufficient one (the follow-through, the return and the 4 ms
        checks are skipped), and cheaper: a search over actions (``ttdrake.kinematics.
        executable``) screens with it and plans fully only at the end.
        """
        plan = self._search(request, start, t_now, q_guess, hit_only=True)
        return HitScreen(plan.feasible, plan.reason, plan.pose_rejected)

    def _search(
        self,
        request: StrokeRequest,
        start: JointState,
        t_now: float,
        q_guess: np.ndarray | None,
        hit_only: bool,
    ) -> StrokePlan:
        """``plan`` (or, ``hit_only``, its steps up to the hit) over the roll search."""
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
        # Wind-ups before single segments (a wind-up at any roll is the better stroke: the roll
        # leaves the bounce as it is). With the lead for one at every roll first, then the search
        # without the wind-up (nothing it plans is lost); with less (late re-plans: a wind-up at
        # another roll than the arm's rarely fits) both at each roll, the cheaper order; screens
        # likewise but the single segment first (the verdict does not depend on the order).
        passes = [(False,)]
        if cfg.wind_up and not hit_only and lead >= _WIND_UP_AT_EVERY_ROLL_LEAD_S:
            passes = [(True,), (False,)]
        elif cfg.wind_up:
            passes = [(False, True) if hit_only else (True, False)]
        first: StrokePlan | None = None
        pose_rejected = True
        wind_up_reason = "" if cfg.wind_up else "disabled"
        for modes in passes:
            for roll in rolls:
                plan = self._plan_with_roll(
                    request, roll, start, t_now, q_guess, lead, timings, hit_only, modes
                )
                if True in modes and not plan.feasible:
                    wind_up_reason = wind_up_reason or plan.wind_up_reason or plan.reason
                if plan.feasible:
                    timings["total"] = 1e3 * (time.perf_counter() - t0)
                    if plan.q_wind is None:
                        plan.wind_up_reason = wind_up_reason or plan.wind_up_reason
                    return plan
                if modes == (True,):
                    continue
                first = plan if first is None else first
                pose_rejected &= plan.pose_rejected
        first.pose_rejected = pose_rejected
        first.wind_up_reason = wind_up_reason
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
        hit_only: bool = False,
        modes: tuple[bool, ...] = (False,),
    ) -> StrokePlan:
        """``plan`` for one blade roll about the normal (rad); accumulates ``timings`` (ms).

        ``modes``: the strokes tried in turn, True a wind-up, False the single segment; a
        rejection gives the single segment's reason where it was tried (the wind-up's goes to
        ``wind_up_reason``). ``hit_only`` stops after the segments to the hit: a passing
        result is marked feasible but carries no trajectory (``screen_hit``'s use only).
        """
        cfg = self.config

        def reject(reason: str, **kw) -> StrokePlan:
            return StrokePlan(False, reason, request, timings_ms=timings, roll=roll, **kw)

        t0 = time.perf_counter()
        target = racket_target(request, roll)
        q_ref = start.q if q_guess is None else q_guess
        q_hit, why = self._hit_configuration(target.X_TR, np.asarray(q_ref, float), roll == 0.0)
        t_ik = time.perf_counter()
        timings["ik"] = timings.get("ik", 0.0) + 1e3 * (t_ik - t0)
        if why:
            return reject(f"unreachable: {why}", target=target, pose_rejected=True)
        if why := self._outside_window(q_hit, q_hit, "at the hit"):
            return reject(why, target=target, q_hit=q_hit, pose_rejected=True)
        n_T = target.X_TR.rotation().matrix()[:, 0]
        qd_hit, spin = hit_joint_velocity_with_normal_spin(
            self.model, q_hit, target.V_TR, n_T, cfg.max_normal_spin
        )
        target = RacketTarget(target.X_TR, np.concatenate([spin * n_T, target.V_TR[3:]]))
        over = np.abs(qd_hit) / QD_MAX
        if np.any(over > 0.98):
            j = int(np.argmax(over))
            return reject(
                f"hit velocity of A{j + 1} {qd_hit[j]:.2f} rad/s over its limit",
                target=target,
                q_hit=q_hit,
                qd_hit=qd_hit,
            )

        tail: list[JerkSpline] | None = None  # follow-through and return: the same for both
        why_not: dict[bool, str] = {}  # why each stroke kind failed
        for wind in modes:
            t_seg = time.perf_counter()
            to_hit, why = segments_to_hit(
                self, start, q_hit, qd_hit, lead, wind, self._outside_segment
            )
            if not why and not hit_only and tail is None:
                tail, why_tail = self._tail(q_hit, qd_hit)
                if why_tail:  # the same for every stroke to this hit
                    return reject(why_tail, target=target, q_hit=q_hit, qd_hit=qd_hit)
            t_traj = time.perf_counter()
            timings["trajectory"] = timings.get("trajectory", 0.0) + 1e3 * (t_traj - t_seg)
            if why:
                why_not[wind] = why
                continue
            if hit_only:
                return StrokePlan(True, "", request, None, target, q_hit, qd_hit, roll=roll)
            trajectory = JointTrajectory(t_now, to_hit + tail, cfg.time_scale)
            why = self.check(trajectory)
            timings["checks"] = timings.get("checks", 0.0) + 1e3 * (time.perf_counter() - t_traj)
            if why:
                why_not[wind] = why
                continue
            return StrokePlan(
                True,
                "",
                request,
                trajectory,
                target,
                q_hit,
                qd_hit,
                trajectory.segment_end_time(len(to_hit) - 1),
                timings,
                roll,
                q_wind=to_hit[1].end.q.copy() if wind else None,
                t_wind=trajectory.segment_end_time(0) if wind else float("nan"),
                t_swing=trajectory.segment_end_time(1) if wind else float("nan"),
                wind_up_reason="" if wind else why_not.get(True, ""),
            )
        return reject(
            why_not.get(False, why_not.get(True, "")),
            target=target,
            q_hit=q_hit,
            qd_hit=qd_hit,
            wind_up_reason=why_not.get(True, ""),
        )

    def _tail(self, q_hit: np.ndarray, qd_hit: np.ndarray) -> tuple[list[JerkSpline], str]:
        """``stroke_tail`` as configured, each segment within its exact extrema; ([], why) if
        it fails."""
        cfg = self.config
        if not cfg.follow_through:
            return [], ""
        try:
            q_ready = self.q_ready if cfg.return_to_ready else None
            tail = stroke_tail(self.backend, q_hit, qd_hit, q_ready)
        except TrajectoryError as err:
            return [], f"no follow-through: {err}"
        wheres = ["in the follow-through"] * len(tail)
        if q_ready is not None:
            wheres[-1] = "on the way back"
        for segment, where in zip(tail, wheres, strict=True):
            if why := self._outside_segment(segment, where):
                return [], why
        return tail, ""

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
        if why := self._outside_window(q.min(axis=0), q.max(axis=0), "on the 4 ms commands"):
            return why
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

    def _hit_configuration(
        self, X_TR: RigidTransform, q_ref: np.ndarray, paper_roll: bool
    ) -> tuple[np.ndarray | None, str]:
        """IK for the racket pose X_TR near q_ref (rad): (q_hit, "") or (None or q, why).

        Remembered for the last ``_IK_CACHE_SIZE`` (pose, reference) pairs: the pose does not
        depend on the racket speed, so a search over speeds (``ttdrake.kinematics.executable``)
        solves each pose once. The result is the same as solving again (a pure function).
        """
        cfg = self.config
        use_solver = paper_roll or cfg.ik_polish
        key = (X_TR.GetAsMatrix34().tobytes(), q_ref.tobytes(), use_solver)
        if key not in self._ik_cache:
            if use_solver:
                ik = self.ik.solve(X_TR, q_ref, cfg.ik_polish)
                q_hit, why = ik.q, "" if ik.success else ik.reason
            else:
                # Rolled blades: the closed form only (unless ``ik_polish``). It is complete
                # (every branch, every turn of A4 and A6), so Drake's solver would only spend
                # its iteration limit proving that there is no solution.
                q_hit = self.ik.closed_form(X_TR, q_ref)
                why = "" if q_hit is not None else "no closed-form solution inside the limits"
            if len(self._ik_cache) >= _IK_CACHE_SIZE:
                self._ik_cache.pop(next(iter(self._ik_cache)))  # the oldest entry
            self._ik_cache[key] = (q_hit, why)
        q_hit, why = self._ik_cache[key]
        return (None if q_hit is None else q_hit.copy()), why

    def _outside_segment(self, segment: JerkSpline, where: str) -> str:
        """Empty if the segment's exact position extrema are inside the joint limits and the
        RSI correction window, else why."""
        lo, hi = segment.position_extrema()
        return _outside_limits(lo, hi, where) or self._outside_window(lo, hi, where)

    def _outside_window(self, lo: np.ndarray, hi: np.ndarray, where: str) -> str:
        """Empty if joint angles between ``lo`` and ``hi`` (rad, per joint) stay within the RSI
        correction window, else why (naming the joint furthest outside and its excursion)."""
        if self.rsi_start is None:
            return ""
        w = self.config.rsi_window_rad
        below = self.rsi_start - w - lo
        above = hi - (self.rsi_start + w)
        excess = np.maximum(below, above)
        if np.all(excess <= 1e-9):
            return ""
        j = int(np.argmax(excess))
        offset = (lo[j] if below[j] >= above[j] else hi[j]) - self.rsi_start[j]
        return (
            f"outside the RSI correction window: A{j + 1} reaches {np.rad2deg(offset):.1f} deg "
            f"from the start pose {where} (window +-{np.rad2deg(w):.0f} deg)"
        )


def _outside_limits(lo: np.ndarray, hi: np.ndarray, where: str) -> str:
    """Empty if joint angles between ``lo`` and ``hi`` (rad, per joint; a segment's exact
    extrema) stay inside the position limits, else why."""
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
    "HitScreen",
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
