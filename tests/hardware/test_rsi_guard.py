"""The RSI motion guard: clamps, per-cycle step limits, watchdog ramp-down without jumps."""

from __future__ import annotations

import numpy as np
import pytest

from ttdrake.hardware.kr6_limits import KR6_LIMITS, WorkspaceFence
from ttdrake.hardware.rsi_emulator import HOME_Q
from ttdrake.hardware.rsi_guard import HOLDING, RAMPING, TRACKING, GuardConfig, MotionGuard

DT = 0.004
V = KR6_LIMITS.v_max
A = KR6_LIMITS.a_max


def _run(guard: MotionGuard, commands: list[np.ndarray | None]) -> np.ndarray:
    return np.array([guard.step(c, usable=c is not None) for c in commands])


def _derivatives(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = np.diff(q, axis=0) / DT
    return v, np.diff(v, axis=0) / DT


def _fast_trajectory(n: int) -> list[np.ndarray]:
    """A feasible motion within the speed, acceleration and +-90 deg correction limits."""
    t = np.arange(n) * DT
    w = 2.0 * np.pi * 0.5
    amp = np.minimum(np.minimum(0.5 * V / w, 0.9 * A / w**2), 0.5)
    return [HOME_Q + amp * (1.0 - np.cos(w * ti)) for ti in t]


def test_feasible_trajectory_is_passed_through_exactly() -> None:
    cmds = _fast_trajectory(200)
    guard = MotionGuard(GuardConfig(), HOME_Q)
    out = _run(guard, cmds)
    assert guard.mode == TRACKING
    np.testing.assert_allclose(out[5:], np.array(cmds)[5:], atol=1e-12)


def test_commands_are_clamped_to_joint_limits_and_window() -> None:
    guard = MotionGuard(GuardConfig(fence=None), HOME_Q)
    beyond = HOME_Q + np.array([4.0, -4.0, 4.0, 4.0, -4.0, 8.0])
    out = _run(guard, [beyond] * 1500)
    lo = np.maximum(KR6_LIMITS.q_min, HOME_Q - np.deg2rad(90))
    hi = np.minimum(KR6_LIMITS.q_max, HOME_Q + np.deg2rad(90))
    assert np.all(out >= lo - 1e-12) and np.all(out <= hi + 1e-12)
    # A2 starts at -90 deg: its window reaches -180, inside the -190 joint limit.
    np.testing.assert_allclose(out[-1], np.clip(beyond, lo, hi), atol=1e-9)
    assert guard.counters.position_clamped > 0


def test_a_jump_is_taken_within_speed_and_acceleration_limits() -> None:
    guard = MotionGuard(GuardConfig(fence=None), HOME_Q)
    target = HOME_Q + np.deg2rad([60, -30, 40, 80, 60, 85])
    out = _run(guard, [target] * 1000)
    v, a = _derivatives(np.vstack([HOME_Q, out]))
    assert np.all(np.abs(v) <= V + 1e-9)
    assert np.all(np.abs(a) <= A * 1.000001 + 1e-6)
    np.testing.assert_allclose(out[-1], target, atol=1e-3)


def test_speed_override_scales_the_step() -> None:
    guard = MotionGuard(GuardConfig(fence=None, speed_override=0.1), HOME_Q)
    target = HOME_Q + np.deg2rad([60, -30, 40, 80, 60, 85])
    out = _run(guard, [target] * 300)
    v, _ = _derivatives(np.vstack([HOME_Q, out]))
    assert np.all(np.abs(v) <= 0.1 * V + 1e-9)
    assert np.max(np.abs(v[:, 3]) / V[3]) > 0.09  # it does move at the reduced speed


@pytest.mark.parametrize("override", [1.0, 0.25])
def test_watchdog_ramps_to_rest_within_acceleration_limits(override: float) -> None:
    guard = MotionGuard(GuardConfig(speed_override=override), HOME_Q)
    cmds: list[np.ndarray | None] = _fast_trajectory(125)  # mid-stroke: moving fast
    cmds += [None] * 600  # commands go stale
    out = _run(guard, cmds)
    v, a = _derivatives(np.vstack([HOME_Q, out]))
    moving = np.abs(v[124])
    assert np.all(moving[[0, 3, 5]] > 0.1)  # the stroke was under way
    assert np.all(np.abs(a[125:]) <= A * override * 1.000001 + 1e-6)  # ramp, no instant hold
    assert np.all(np.abs(v) <= V * override + 1e-9)  # no jump
    assert guard.mode == HOLDING
    np.testing.assert_allclose(v[-10:], 0.0, atol=1e-12)  # at rest
    # All joints stop together: the ramp keeps the direction of motion.
    t_stop = np.array([np.argmax(np.abs(v[125:, j]) < 1e-12) for j in range(6) if moving[j] > 0])
    assert t_stop.max() - t_stop.min() <= 1


def test_tracking_resumes_smoothly_after_a_ramp() -> None:
    guard = MotionGuard(GuardConfig(), HOME_Q)
    traj = _fast_trajectory(600)
    cmds: list[np.ndarray | None] = traj[:125] + [None] * 50 + traj[175:]
    out = _run(guard, cmds)
    v, a = _derivatives(np.vstack([HOME_Q, out]))
    assert np.all(np.abs(a[125:]) <= A * 1.000001 + 1e-6)
    assert guard.mode == TRACKING
    np.testing.assert_allclose(out[-1], traj[-1], atol=1e-3)


def test_non_finite_and_fenced_commands_are_refused() -> None:
    fence = WorkspaceFence(p_min=(-1.2, -1.2, 0.6), p_max=(1.2, 1.2, 1.6))
    guard = MotionGuard(GuardConfig(fence=fence), HOME_Q)
    guard.step(HOME_Q)
    nan = HOME_Q.copy()
    nan[2] = np.nan
    assert guard.target_for(nan) is None
    low = HOME_Q + np.deg2rad([0, 60, 0, 0, 0, 0])  # upper arm forward and down: below z=0.6
    assert guard.target_for(low) is None
    assert guard.counters.non_finite_rejected == 1 and guard.counters.fence_rejected == 1
    out = _run(guard, [low] * 50)
    np.testing.assert_allclose(out[-1], HOME_Q, atol=1e-12)  # never moved towards it
    assert guard.mode in (RAMPING, HOLDING)


def test_correction_is_relative_to_the_start_pose() -> None:
    guard = MotionGuard(GuardConfig(), HOME_Q)
    cmd = HOME_Q + np.deg2rad([0.1, 0, 0, 0, 0, 0])
    for _ in range(20):
        guard.step(cmd)
    np.testing.assert_allclose(guard.correction, np.deg2rad([0.1, 0, 0, 0, 0, 0]), atol=1e-9)


def test_fence_points_are_the_urdf_frames() -> None:
    """The fence's wrist, flange and racket points (pydrake-free FK) against link_5, link_6 and
    racket_centre of the robot model, in the base frame K, at random joint angles; the racket
    point is the pitched mount's blade centre p_6R, and it is a point the fence checks."""
    from ttdrake.hardware.kr6_limits import forward_kinematics, mount_p_6R
    from ttdrake.kinematics.kr6 import Q_READY, p_6R
    from ttdrake.kinematics.robot import X_TK, build_robot_model

    np.testing.assert_array_equal(mount_p_6R(), p_6R)
    np.testing.assert_array_equal(WorkspaceFence().p_6R, p_6R)
    model = build_robot_model()
    X_KT = X_TK.inverse()
    rng = np.random.default_rng(8)
    for q in rng.uniform(KR6_LIMITS.q_min, KR6_LIMITS.q_max, (50, 6)):
        points = forward_kinematics(q)
        for key, frame in (("p_KW", "link_5"), ("p_K6", "link_6"), ("p_KR", "racket_centre")):
            p_K = X_KT.multiply(model.X_TF(q, frame)).translation()
            np.testing.assert_allclose(points[key], p_K, rtol=0, atol=1e-9)
    # At the ready pose the racket stands above the flange: a box whose top lies between them
    # refuses the pose because of the racket point alone.
    z = {k: p[2] for k, p in forward_kinematics(Q_READY).items()}
    assert z["p_KR"] > z["p_K6"] + 0.05 and z["p_KR"] > z["p_KW"]
    top = 0.5 * (z["p_KR"] + max(z["p_K6"], z["p_KW"]))
    assert not WorkspaceFence(p_max=(1.2, 1.2, top)).contains(Q_READY)
    assert WorkspaceFence(p_max=(1.2, 1.2, z["p_KR"] + 1e-3)).contains(Q_READY)


def test_default_fence_admits_every_command_of_planned_strokes() -> None:
    """Every 4 ms command of strokes the planner accepts (seeded draws of the serve and the
    oscillating machine) lies inside the default fence: the guard would not refuse a real
    stroke. The arm comes within 0.5 m of the box's faces (the check has something to check)."""
    from ttdrake.hardware.kr6_limits import forward_kinematics
    from ttdrake.kinematics.kr6 import Q_READY
    from ttdrake.kinematics.planner import StrokePlanner, StrokeRequest
    from ttdrake.kinematics.trajectory import JointState
    from ttdrake.physics.racket import ALPHA_RANGE, BETA_RANGE, SPEED_RANGE
    from ttdrake.scenarios import make_scenario

    fence = WorkspaceFence()
    planner = StrokePlanner()
    start = JointState(Q_READY)
    lo, hi = np.asarray(fence.p_min), np.asarray(fence.p_max)
    closest, strokes = np.inf, 0
    for name in ("serve", "machine_oscillating"):
        rng = np.random.default_rng(5)
        balls = make_scenario(name).sample(rng, 8)
        for state, t_flight in zip(balls.hit_state, balls.hit_time, strict=True):
            action = [
                rng.uniform(*ALPHA_RANGE),
                rng.uniform(*BETA_RANGE),
                rng.uniform(*SPEED_RANGE),
            ]
            request = StrokeRequest(state[:3], state[3:6], np.array(action), t_flight - 0.1)
            plan = planner.plan(request, start, 0.0)
            if not plan.feasible:
                continue
            strokes += 1
            traj = plan.trajectory
            times = traj.t_start + DT * np.arange(int((traj.t_end - traj.t_start) / DT) + 2)
            for k, q in enumerate(traj.positions(times)):
                points = np.array(list(forward_kinematics(q).values()))  # wrist, flange, racket
                margin = float(np.min(np.concatenate([points - lo, hi - points])))
                assert margin >= 0.0, (name, q)
                assert k % 25 or fence.contains(q)  # the guard's own test on some of them
                closest = min(closest, margin)
    assert strokes >= 14 and 0.0 < closest < 0.5


@pytest.mark.parametrize("cut", [70, 90, 110])
def test_a_ramp_towards_a_limit_stops_at_it_within_the_acceleration_limit(cut: int) -> None:
    """A1 races for the edge of its window (a clamped command) while A2, whose acceleration
    limit is three times lower, sets the pace of the common ramp. The command is withdrawn
    ``cut`` cycles in: A1 brakes on its own curve and stops at the edge at the latest (the common
    ramp carried it past the edge, where it stopped dead: up to 20 x a_max)."""
    guard = MotionGuard(GuardConfig(fence=None), HOME_Q)
    target = HOME_Q + np.array([3.0, 0.6, 0, 0, 0, 0])  # A1 clamped to HOME_Q + 90 deg
    out = _run(guard, [target] * cut + [None] * 400)
    v, a = _derivatives(np.vstack([HOME_Q, out]))
    assert np.max(np.abs(v[cut - 1, :2])) > 1.0  # both were moving when the command went
    assert np.all(np.abs(a) <= A * 1.000001 + 1e-6)
    assert guard.counters.ramp_limit_stops == 0 and guard.mode == HOLDING
    assert np.all(out[:, 0] <= HOME_Q[0] + np.deg2rad(90.0) + 1e-12)


def test_the_fence_shortcut_decides_exactly_as_the_fence() -> None:
    """The guard skips the forward kinematics for a target closer to an admitted one than the
    fence margin allows (every point moves at most reach_m * sum(|dq|)): on a seeded random walk
    in and out of a tight box its decisions are those of ``fence.contains``, and the bound holds
    on random pairs of configurations."""
    from ttdrake.hardware.kr6_limits import forward_kinematics

    fence = WorkspaceFence(p_min=(-1.2, -1.2, 0.6), p_max=(1.2, 1.2, 1.6))
    rng = np.random.default_rng(2)
    reach = fence.reach_m()
    for _ in range(200):
        q0, q1 = rng.uniform(KR6_LIMITS.q_min, KR6_LIMITS.q_max, (2, 6))
        moved = max(
            np.linalg.norm(a - b)
            for a, b in zip(
                forward_kinematics(q0).values(), forward_kinematics(q1).values(), strict=True
            )
        )
        assert moved <= reach * np.sum(np.abs(q1 - q0)) + 1e-12
    guard = MotionGuard(GuardConfig(fence=fence), HOME_Q)
    q = HOME_Q.copy()
    decisions = []
    for _ in range(3000):
        q = np.clip(q + rng.normal(0.0, 0.01, 6), guard.q_lo, guard.q_hi)
        accepted = guard.target_for(q) is not None
        assert accepted == fence.contains(q)
        decisions.append(accepted)
    assert 0.2 < np.mean(decisions) < 0.95  # the walk did cross the fence, both ways
