"""The wind-up stroke: go early to a wind-up pose, wait there at rest, swing in a short time.

Why. A stroke planned as one segment from the arm's state to the hit state (q_hit, qd_hit),
stretched to the whole lead (``minimum_duration`` = the time left), dawdles along the whole
path: 0.25 s before the hit the arm is still far from it, and from there a hit moved by a
centimetre or two needs the whole swing again, so the refinements that come after the serve's
bounce (0.2-0.3 s before the hit) are rejected as too late. A player instead goes to a wind-up
early and swings from it in a short time; a late correction is a small change of a swing that
starts from rest.

The stroke, on the nominal clock (``StrokePlanner`` scales it by ``PlannerConfig.time_scale``):

1. approach: the time-optimal segment from the arm's current state to rest at q_wind;
2. hold: at rest at q_wind (``trajectory.hold_segment``) until t_hit - T_swing;
3. swing: from rest at q_wind to (q_hit, qd_hit, qdd = 0) in exactly T_swing (Ruckig's
   ``minimum_duration``), so the hit is exact as before: the three durations add up to the lead.

The swing time ``swing_time``: joint j needs at least t_j to go from rest to qd_hit[j] with its
acceleration limit a_j and jerk limit J_j (an acceleration pulse up to a_j and back to 0):
t_j = |v| / a_j + a_j / J_j where |v| >= a_j^2 / J_j, else 2 sqrt(|v| / J_j). T_swing =
max(``swing_min_s``, max_j t_j + ``swing_margin_s``): the margin is the swing's slack for a late
re-plan. Chosen (``PlannerConfig``: 0.15 s and 0.06 s) on the late refinement of
benchmarks/planning.py (a plan 0.8 s before the hit, the hit moved by 2 cm and 15 ms), 234
realistic-world serves with uniform actions (seeds 0 and 5 of 120), refined 0.2 / 0.25 / 0.3 s
before the hit: accepted 0.85 / 0.95 / 0.97 with (0.15 s, 0.03 s), 0.89 / 0.97 / 0.99 with
(0.15 s, 0.06 s) and with (0.2 s, 0.03 s), 0.83 / 0.94 / 0.96 with (0.25 s, 0.03 s); without the
wind-up 0.40 / 0.73 / 0.87. A lower bound below a human's 0.25 s: approach + T_swing must fit
the first plan's lead, and low balls need A2 (6.9 rad/s^2) to travel 0.4-0.6 rad from the ready
pose, a rest-to-rest move of about 0.6 s; at the benchmark's leads (0.1 s after the launch) 0.2 s
gave wind-ups to 79 of 100 feasible paper-world machine balls and 53 of 95 recorded rallies,
(0.15 s, 0.06 s) 90 and 62.

The wind-up pose ``wind_up_pose``. The start: q_wind = q_hit - qd_hit T_swing / 2. An
acceleration pulse symmetric in time (a(t) = a(T - t)) that takes a joint from rest to v in T
covers exactly v T / 2 (v(t) + v(T - t) = v), and with T >= t_j one exists within the limits, so
Ruckig finds the swing, each joint moving monotonically to the hit. Refined: a joint may start
anywhere its swing can still reach (q_hit, qd_hit) in T_swing with at most
``swing_accel_fraction`` of its acceleration limit (``swing_distance_range``: bang-bang profiles,
jerk ignored, hence a fraction below 1), and takes the point of that range nearest where the arm
would stop (``stopping_point``): a shorter approach, and on a re-plan from the hold the old
wind-up pose itself where it is still in range (no approach at all). 0.3 (the default) costs no
slack measured: refinements 0.25 s before the hit accepted 0.97 / 0.93 (seeds 0 / 5) at 0 and
0.3, 0.98 / 0.92 at 0.5, 0.96 / 0.91 at 0.7; it adds a few wind-ups at short leads (93, 79, 53
against 92, 75, 50 of the paper world's serves, machine balls and rallies above). Then clipped
``WIND_UP_MARGIN_DEG`` inside the joint limits and the RSI window (the forearm-up arm winds A3
back towards its -120 deg limit); a swing that cannot make it from there is too long, and the
planner takes the single segment.

Re-planning is the same call from the arm's current (commanded) state. In the approach or the
hold, the new request gets its own approach (from there to its wind-up pose, near the old one)
and swing where approach + T_swing fit the time left; otherwise (a first plan without the lead,
a refinement just before or in the swing) ``wind_up_segments`` raises ``TrajectoryTooLong`` and
the planner plans the single segment from the current state, as without the wind-up: from the
hold (at rest, a swing's distance from the hit, with the margin's slack) that segment reaches a
hit moved by centimetres in time, where from the stretched segment's slow mid-way state it does
not.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ttdrake.kinematics.robot import Q_MAX, Q_MIN, QDDD_MAX
from ttdrake.kinematics.trajectory import (
    JerkSpline,
    JointState,
    TrajectoryError,
    TrajectoryTooLong,
    hold_segment,
)

if TYPE_CHECKING:
    from collections.abc import Callable

    from ttdrake.kinematics.planner import StrokePlanner

WIND_UP_MARGIN_DEG = 1.0  # deg, a wind-up pose keeps this far inside the limits and the window


def swing_time(
    qd_hit: np.ndarray,
    qdd_max: np.ndarray,
    qddd_max: np.ndarray,
    margin_s: float,
    minimum_s: float,
) -> float:
    """T_swing (s): the longest time any joint needs from rest to its hit velocity ``qd_hit``
    (rad/s) with acceleration limits ``qdd_max`` (rad/s^2) and jerk limits ``qddd_max``
    (rad/s^3), plus ``margin_s``, and at least ``minimum_s`` (see the module docstring)."""
    v = np.abs(np.asarray(qd_hit, float))
    a = np.asarray(qdd_max, float)
    j = np.asarray(qddd_max, float)
    t = np.where(v >= a * a / j, v / a + a / j, 2.0 * np.sqrt(v / j))
    return float(max(minimum_s, float(np.max(t)) + margin_s))


def planner_swing_time(planner: StrokePlanner, qd_hit: np.ndarray) -> float:
    """T_swing (s, nominal clock) of a stroke to the hit velocity ``qd_hit`` (rad/s) with a
    planner's backend limits and settings: the swing ``wind_up_stroke`` plans, and the time
    before the hit from which a stroke is committed (a re-plan after its start would have to
    change a swing under way)."""
    backend, config = planner.backend, planner.config
    qdd = np.asarray(backend.qdd_max, float)
    qddd = getattr(backend, "qddd_max", QDDD_MAX)  # (KTO bounds no jerk: the robot's)
    return swing_time(qd_hit, qdd, qddd, config.swing_margin_s, config.swing_min_s)


def swing_distance_range(
    qd_hit: np.ndarray, swing_s: float, qdd: np.ndarray, qd_max: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(d_min, d_max) per joint (rad): the distances q_hit - q_wind a joint can cover from rest
    to ``qd_hit`` (rad/s) in exactly ``swing_s`` with accelerations within +-``qdd`` (rad/s^2)
    and speeds within ``qd_max`` (rad/s), jerk ignored: bang-bang profiles (the farthest
    accelerates first and brakes to qd_hit, the nearest backs off first), with a cruise at the
    speed limit where they would exceed it. Where |qd_hit| > qdd swing_s both are NaN."""
    u = np.abs(np.asarray(qd_hit, float))
    a = np.asarray(qdd, float)
    vm = np.asarray(qd_max, float)
    T = float(swing_s)
    # farthest: +a until the peak, then -a down to u at T (or cruise at vm between)
    peak = 0.5 * (u + a * T)
    t1 = peak / a
    far = 0.5 * peak * t1 + 0.5 * (peak + u) * (T - t1)
    cruise = T - vm / a - (vm - u) / a
    far = np.where(peak > vm, vm * vm / (2 * a) + (vm * vm - u * u) / (2 * a) + vm * cruise, far)
    # nearest: -a until the trough, then +a up to u at T (or cruise at -vm between)
    t1 = 0.5 * (a * T - u) / a
    trough = -a * t1
    near = -0.5 * a * t1 * t1 + 0.5 * (trough + u) * (T - t1)
    cruise = T - vm / a - (vm + u) / a
    near = np.where(-trough > vm, (u * u - 2 * vm * vm) / (2 * a) - vm * cruise, near)
    bad = u > a * T * (1.0 + 1e-12)
    far, near = np.where(bad, np.nan, far), np.where(bad, np.nan, near)
    # the ranges for qd_hit < 0 are the mirror images
    sign = np.where(np.asarray(qd_hit, float) < 0.0, -1.0, 1.0)
    lo, hi = np.where(sign > 0, near, -far), np.where(sign > 0, far, -near)
    return lo, hi


def wind_up_pose(
    q_hit: np.ndarray,
    qd_hit: np.ndarray,
    swing_s: float,
    q_ref: np.ndarray | None = None,
    accel_fraction: float = 0.0,
    qdd_max: np.ndarray | None = None,
    qd_max: np.ndarray | None = None,
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """The wind-up pose q_wind (rad) for a swing of ``swing_s`` seconds to (q_hit, qd_hit).

    With ``accel_fraction`` 0 (or no ``q_ref``): q_hit - qd_hit T_swing / 2, where a symmetric
    acceleration pulse from rest starts. Else each joint goes as near ``q_ref`` (rad, where the
    approach would stop) as a swing using at most ``accel_fraction`` of its acceleration limit
    ``qdd_max`` (and at least what the symmetric pulse needs) allows (``swing_distance_range``):
    a shorter approach, at the cost of that share of the swing's slack. Then clipped into
    ``bounds`` (lo, hi), rad (the joint limits and the RSI window, less a margin)."""
    q_hit = np.asarray(q_hit, float)
    qd_hit = np.asarray(qd_hit, float)
    q_wind = q_hit - 0.5 * float(swing_s) * qd_hit
    if q_ref is not None and accel_fraction > 0.0:
        qdd = np.maximum(accel_fraction * np.asarray(qdd_max, float), np.abs(qd_hit) / swing_s)
        d_lo, d_hi = swing_distance_range(qd_hit, swing_s, qdd, qd_max)
        ok = np.isfinite(d_lo) & np.isfinite(d_hi)
        near = np.clip(np.asarray(q_ref, float), q_hit - np.where(ok, d_hi, 0), q_hit - d_lo)
        q_wind = np.where(ok, near, q_wind)
    if bounds is not None:
        q_wind = np.clip(q_wind, bounds[0], bounds[1])
    return q_wind


def stopping_point(start: JointState, qdd_max: np.ndarray) -> np.ndarray:
    """Where each joint would come to rest braking at ``qdd_max`` (rad/s^2) from ``start``'s
    velocity (rad): the reference the wind-up pose is chosen near (acceleration ignored)."""
    qd = np.asarray(start.qd, float)
    return np.asarray(start.q, float) + qd * np.abs(qd) / (2.0 * np.asarray(qdd_max, float))


def wind_up_segments(
    backend,
    start: JointState,
    q_wind: np.ndarray,
    q_hit: np.ndarray,
    qd_hit: np.ndarray,
    lead: float,
    swing_s: float,
    tolerance: float,
) -> list[JerkSpline]:
    """[approach, hold, swing] from ``start`` through rest at ``q_wind`` (rad) to (q_hit,
    qd_hit) in ``lead`` seconds (nominal clock), the swing lasting ``swing_s``.

    ``backend``: a segment generator (``RuckigBackend`` or ``KtoBackend``). The hold lasts
    whatever the approach leaves, so the three durations add up to ``lead`` (to round-off).
    Raises ``TrajectoryTooLong`` where approach + swing need more than ``lead`` +
    ``tolerance`` (s) (its ``duration``: what the wind-up stroke would need), and
    ``TrajectoryError`` where the backend finds no segment.
    """
    q_wind = np.asarray(q_wind, float)
    room = lead - swing_s
    if room < 0.0:
        raise TrajectoryTooLong(swing_s, lead)
    try:
        approach = backend.to_state(start, JointState(q_wind), max_duration=room + tolerance)
    except TrajectoryTooLong as err:
        raise TrajectoryTooLong(err.duration + swing_s, lead) from err
    try:
        swing = backend.to_state(
            JointState(q_wind),
            JointState(np.asarray(q_hit, float), np.asarray(qd_hit, float)),
            minimum_duration=swing_s,
            max_duration=swing_s + tolerance,
        )
    except TrajectoryTooLong as err:
        raise TrajectoryTooLong(approach.duration + err.duration, lead) from err
    hold = hold_segment(q_wind, max(lead - approach.duration - swing.duration, 0.0))
    return [approach, hold, swing]


def check_swing_settings(swing_min_s: float, swing_margin_s: float, accel_fraction: float):
    """Raise ``ValueError`` unless the ``PlannerConfig`` wind-up settings make sense."""
    if not (np.isfinite(swing_min_s) and swing_min_s > 0.0):
        raise ValueError(f"swing_min_s {swing_min_s} s must be finite and positive")
    if not (np.isfinite(swing_margin_s) and swing_margin_s >= 0.0):
        raise ValueError(f"swing_margin_s {swing_margin_s} s must be finite and >= 0")
    if not 0.0 <= accel_fraction < 1.0:  # the distance ranges ignore jerk: 1 is out of reach
        raise ValueError(f"swing_accel_fraction {accel_fraction} outside [0, 1)")


def wind_up_stroke(
    planner: StrokePlanner,
    start: JointState,
    q_hit: np.ndarray,
    qd_hit: np.ndarray,
    lead: float,
) -> list[JerkSpline]:
    """[approach, hold, swing] to (q_hit, qd_hit) in ``lead`` seconds with a planner's backend
    and settings (``PlannerConfig.swing_min_s``, ``swing_margin_s``, ``swing_accel_fraction``,
    ``timing_tolerance``, its RSI window): ``swing_time``, the ``wind_up_pose`` nearest the
    start's ``stopping_point`` and ``WIND_UP_MARGIN_DEG`` inside the joint limits and the
    window, then ``wind_up_segments`` (whose errors it raises)."""
    backend, config = planner.backend, planner.config
    qdd = np.asarray(backend.qdd_max, float)
    swing_s = planner_swing_time(planner, qd_hit)
    margin = np.deg2rad(WIND_UP_MARGIN_DEG)
    lo, hi = Q_MIN + margin, Q_MAX - margin
    if planner.rsi_start is not None:
        lo = np.maximum(lo, planner.rsi_start - config.rsi_window_rad + margin)
        hi = np.minimum(hi, planner.rsi_start + config.rsi_window_rad - margin)
    q_ref = stopping_point(start, qdd)
    q_wind = wind_up_pose(
        q_hit, qd_hit, swing_s, q_ref, config.swing_accel_fraction, qdd, backend.qd_max, (lo, hi)
    )
    return wind_up_segments(
        backend, start, q_wind, q_hit, qd_hit, lead, swing_s, config.timing_tolerance
    )


def segments_to_hit(
    planner: StrokePlanner,
    start: JointState,
    q_hit: np.ndarray,
    qd_hit: np.ndarray,
    lead: float,
    wind: bool,
    outside: Callable[[JerkSpline, str], str],
) -> tuple[list[JerkSpline], str]:
    """The segments from ``start`` to (q_hit, qd_hit, 0) in exactly ``lead`` (s, nominal):
    [approach, hold, swing] (``wind``, ``wind_up_stroke``) or the single segment stretched to
    the lead; ([], why) if they fail, or if ``outside(segment, where)`` (the planner's check of
    a segment's exact position extrema against the limits and the RSI window, checked as soon
    as the segments exist: stricter than the 4 ms samples and cheaper than the rest of the
    stroke) finds a reason."""
    what = "the wind-up stroke" if wind else "the hit"
    try:
        if wind:
            segments = wind_up_stroke(planner, start, q_hit, qd_hit, lead)
        else:
            target = JointState(np.asarray(q_hit, float), np.asarray(qd_hit, float))
            tolerance = planner.config.timing_tolerance
            segment = planner.backend.to_state(
                start, target, minimum_duration=lead, max_duration=lead + tolerance
            )
            segments = [segment]
    except TrajectoryTooLong as err:
        return [], f"too late: {what} needs {err.duration:.3f} s, {lead:.3f} s left"
    except TrajectoryError as err:
        return [], f"no trajectory to {what}: {err}"
    wheres = ("on the way to the wind-up", "at the wind-up", "in the swing")
    for segment, where in zip(segments, wheres if wind else ["on the way to the hit"], strict=True):
        if why := outside(segment, where):
            return [], why
    return segments, ""


__all__ = [
    "WIND_UP_MARGIN_DEG",
    "check_swing_settings",
    "planner_swing_time",
    "segments_to_hit",
    "stopping_point",
    "swing_distance_range",
    "swing_time",
    "wind_up_pose",
    "wind_up_segments",
    "wind_up_stroke",
]
