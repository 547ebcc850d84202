"""The wind-up stroke: approach to rest, hold, swing in a fixed time; exact hits, limits, late
re-plans that the single stretched segment cannot make, the fallback to that segment."""

from __future__ import annotations

import numpy as np
import pytest
from ruckig import InputParameter, Ruckig, Trajectory

from ttdrake.kinematics.planner import (
    PlannerConfig,
    StrokePlanner,
    StrokeRequest,
    limit_violations,
)
from ttdrake.kinematics.robot import Q_MAX, Q_MIN, Q_READY, QD_MAX, QDD_MAX, build_robot_model
from ttdrake.kinematics.trajectory import (
    JointState,
    JointTrajectory,
    RuckigBackend,
    hold_segment,
)
from ttdrake.kinematics.wind_up import swing_distance_range, swing_time, wind_up_pose
from ttdrake.physics.racket import ALPHA_RANGE, BETA_RANGE, SPEED_RANGE
from ttdrake.scenarios import make_scenario

REQUEST = StrokeRequest(
    np.array([-0.2, 0.1, 0.3]), np.array([-5.0, 0.3, 0.5]), np.array([0.1, 0.15, 1.2]), 1.0
)
WINDOW = np.deg2rad(90.0)


@pytest.fixture(scope="module")
def model():
    return build_robot_model()


@pytest.fixture(scope="module")
def planner(model):
    return StrokePlanner(model)


@pytest.fixture(scope="module")
def single(model):
    return StrokePlanner(model, PlannerConfig(wind_up=False))


def test_hold_segment_is_at_rest_for_its_duration():
    q = Q_READY + 0.1
    hold = hold_segment(q, 0.3)
    assert hold.duration == 0.3
    s, sd, sdd = hold.evaluate(np.linspace(0.0, 0.3, 7))
    np.testing.assert_array_equal(s, np.tile(q, (7, 1)))
    assert not sd.any() and not sdd.any()
    lo, hi = hold.position_extrema()
    np.testing.assert_array_equal(lo, q)
    np.testing.assert_array_equal(hi, q)
    # Between two moves on one clock: the trajectory waits there for exactly 0.3 s.
    backend = RuckigBackend()
    there = backend.to_state(JointState(Q_READY), JointState(q))
    back = backend.to_state(JointState(q), JointState(Q_READY))
    traj = JointTrajectory(2.0, [there, hold, back])
    t1 = traj.segment_end_time(0)
    assert traj.segment_end_time(1) == pytest.approx(t1 + 0.3, abs=1e-12)
    q_s, qd_s, _ = traj.sample_many(t1 + np.array([0.0, 0.1, 0.2999]))
    np.testing.assert_allclose(q_s, np.tile(q, (3, 1)), atol=1e-12)
    np.testing.assert_allclose(qd_s, 0.0, atol=1e-12)
    with pytest.raises(ValueError):
        hold_segment(q, -0.1)


def test_swing_time_is_the_slowest_joints_pulse_plus_the_margin():
    a = np.array([6.0, 30.0, 100.0])
    j = 50.0 * a  # the acceleration ramps take 20 ms
    # 3 rad/s on a joint with 30 rad/s^2 reaches the limit: 3 / 30 + 0.02 = 0.12 s; 0.05 rad/s
    # on 6 rad/s^2 does not (0.05 < 36 / 300): a triangle, 2 sqrt(0.05 / 300) = 0.0258 s.
    assert swing_time(np.array([0.05, -3.0, 0.0]), a, j, 0.03, 0.1) == pytest.approx(0.15)
    assert swing_time(np.array([0.05, 0.0, 0.0]), a, j, 0.0, 0.0) == pytest.approx(
        2.0 * np.sqrt(0.05 / 300.0)
    )
    assert swing_time(np.zeros(3), a, j, 0.03, 0.25) == 0.25  # the lower bound


def test_symmetric_wind_up_pose_swings_in_exactly_t_swing_without_overshoot():
    """From rest at q_hit - qd_hit T / 2 Ruckig reaches (q_hit, qd_hit) in exactly T (a
    symmetric pulse covers v T / 2), each joint moving monotonically towards the hit."""
    backend = RuckigBackend()
    q_hit = Q_READY + np.array([0.2, 0.1, 0.3, -0.2, 0.1, 0.3])
    qd_hit = np.array([-2.0, -0.6, 4.0, 2.5, -3.0, 1.0])
    T = swing_time(qd_hit, backend.qdd_max, backend.qddd_max, 0.03, 0.15)
    q_wind = wind_up_pose(q_hit, qd_hit, T)
    np.testing.assert_allclose(q_hit - q_wind, 0.5 * T * qd_hit, atol=1e-15)
    swing = backend.to_state(JointState(q_wind), JointState(q_hit, qd_hit), minimum_duration=T)
    assert swing.duration == pytest.approx(T, abs=1e-9)
    q, qd, _ = swing.evaluate(np.linspace(0.0, T, 400))
    np.testing.assert_allclose(q[-1], q_hit, atol=1e-9)
    np.testing.assert_allclose(qd[-1], qd_hit, atol=1e-9)
    assert np.all(qd * np.sign(qd_hit) >= -1e-9)  # no joint turns back


def test_swing_distance_range_is_what_a_fast_jerk_profile_can_cover_in_t():
    """Just inside [d_min, d_max] a (nearly jerk-free) Ruckig profile from rest reaches the hit
    velocity in exactly T; just outside it needs longer, on either side, at either sign."""
    a = np.array([6.76, 30.8, 130.0, 130.0, 130.0, 260.0])
    vmax = 0.98 * QD_MAX
    T = 0.2
    v = np.array([-0.5, 4.0, 0.0, 2.0, -6.0, 5.0])
    lo, hi = swing_distance_range(v, T, a, vmax)
    assert np.all(lo < 0.5 * v * T) and np.all(0.5 * v * T < hi)

    def duration(d: np.ndarray) -> float:
        inp = InputParameter(6)
        inp.current_position, inp.current_velocity, inp.current_acceleration = (np.zeros(6),) * 3
        inp.target_position, inp.target_velocity, inp.target_acceleration = d, v, np.zeros(6)
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = vmax, a, 1e6 * a
        inp.minimum_duration = T
        traj = Trajectory(6)
        Ruckig(6).calculate(inp, traj)
        return float(traj.duration)

    for k in range(6):
        for edge, outward in ((lo, -1.0), (hi, 1.0)):
            d = 0.5 * v * T
            d[k] = edge[k] - outward * 1e-3
            assert duration(d) == pytest.approx(T, abs=1e-6)
            d[k] = edge[k] + outward * 1e-3
            assert duration(d) > T + 1e-5
    assert np.all(np.isnan(swing_distance_range(np.array([7.0]), 0.2, np.array([30.0]), vmax[:1])))


def test_wind_up_plan_hits_exactly_and_waits_at_rest(planner, model):
    plan = planner.plan(REQUEST, JointState(Q_READY), 0.0)
    assert plan.feasible, plan.reason
    assert plan.q_wind is not None and plan.wind_up_reason == ""
    traj = plan.trajectory
    assert len(traj.segments) == 5  # approach, hold, swing, follow-through, return
    # The hit: exactly at the hit time, in the hit configuration at the hit velocity.
    assert plan.t_hit == pytest.approx(REQUEST.t_hit, abs=1e-9)
    s = traj.sample(plan.t_hit)
    np.testing.assert_allclose(s.q, plan.q_hit, atol=1e-9)
    np.testing.assert_allclose(s.qd, plan.qd_hit, atol=1e-9)
    X = model.X_TR(s.q)
    np.testing.assert_allclose(X.translation(), plan.target.X_TR.translation(), atol=1e-6)
    V = model.racket_spatial_velocity(s.q, s.qd)
    np.testing.assert_allclose(V, plan.target.V_TR, atol=1e-6)
    assert V[3] == pytest.approx(1.2, abs=1e-6)
    # The swing takes T_swing from rest at the wind-up pose; the approach is time-optimal.
    backend = planner.backend
    cfg = planner.config
    T = swing_time(plan.qd_hit, backend.qdd_max, backend.qddd_max, cfg.swing_margin_s, 0.15)
    assert T > cfg.swing_min_s == 0.15  # the slowest joint needs more than the lower bound
    assert plan.t_hit - plan.t_swing == pytest.approx(T, abs=1e-9)
    fastest = backend.to_state(JointState(Q_READY), JointState(plan.q_wind))
    assert plan.t_wind == pytest.approx(fastest.duration, abs=1e-9)
    assert plan.t_swing - plan.t_wind > 0.3  # a long wait with a 1 s lead
    # The hold: at rest at q_wind, exactly.
    hold = np.linspace(plan.t_wind, plan.t_swing, 50)
    q, qd, qdd = traj.sample_many(hold)
    np.testing.assert_allclose(q, np.tile(plan.q_wind, (50, 1)), atol=1e-12)
    np.testing.assert_allclose(qd, 0.0, atol=1e-12)
    np.testing.assert_allclose(qdd, 0.0, atol=1e-12)
    # Every limit and the RSI window, on dense samples, the 4 ms commands and the exact extrema.
    times = np.arange(0.0, traj.t_end, 0.001)
    q, qd, qdd = traj.sample_many(times)
    assert np.all(q >= Q_MIN) and np.all(q <= Q_MAX)
    assert np.all(np.abs(qd) <= QD_MAX + 1e-9) and np.all(np.abs(qdd) <= QDD_MAX + 1e-9)
    assert limit_violations(q[::4], 0.004) == 0
    assert np.all(np.abs(q - Q_READY) <= WINDOW)
    for seg in traj.segments:
        lo, hi = seg.position_extrema()
        assert np.all(lo >= Q_READY - WINDOW) and np.all(hi <= Q_READY + WINDOW)
    assert not any(model.has_collisions(qi) for qi in q[::20])
    np.testing.assert_allclose(traj.sample(traj.t_end + 0.1).q, Q_READY, atol=1e-9)


def test_replan_during_the_hold_keeps_a_wind_up_and_after_the_swing_began_one_segment(planner):
    first = planner.plan(REQUEST, JointState(Q_READY), 0.0)
    moved = StrokeRequest(
        REQUEST.p_TB + np.array([0.0, 0.015, -0.01]), REQUEST.v_TB, REQUEST.action, 1.01
    )
    # Holding (0.5 s, the hold lasts from 0.30 to 0.83 s): a new approach and swing.
    t_re = 0.5
    start = first.trajectory.sample(t_re)
    assert not start.qd.any()
    again = planner.plan(moved, start, t_re, first.q_hit)
    assert again.feasible and again.q_wind is not None, again.reason
    assert again.t_hit == pytest.approx(1.01, abs=1e-9)
    assert np.max(np.abs(again.q_wind - first.q_wind)) < 0.05  # rad: close to the old one
    np.testing.assert_allclose(again.trajectory.sample(t_re).q, start.q, atol=1e-12)
    # 20 ms into the swing: no room for a wind-up, the single segment from the swing's state
    # (a small change: from a moving arm a centimetre needs more than the 0.13 s left).
    t_re = first.t_swing + 0.02
    start = first.trajectory.sample(t_re)
    nudged = StrokeRequest(
        REQUEST.p_TB + np.array([0.0, 0.0, -0.005]), REQUEST.v_TB, REQUEST.action, 1.005
    )
    late = planner.plan(nudged, start, t_re, first.q_hit)
    assert late.feasible and late.q_wind is None, late.reason
    assert late.wind_up_reason.startswith("too late: the wind-up stroke needs")
    assert late.t_hit == pytest.approx(1.005, abs=1e-9)
    s = late.trajectory.sample(t_re)
    np.testing.assert_allclose(s.q, start.q, atol=1e-9)
    np.testing.assert_allclose(s.qd, start.qd, atol=1e-9)


def test_without_lead_for_a_wind_up_the_stroke_is_planned_as_before(planner, single):
    """0.3 s from the ready pose: the wind-up (0.47 s at the paper's roll) does not fit, the
    single segment (rolled -15 deg) does, and the plan is the one without the wind-up."""
    short = StrokeRequest(REQUEST.p_TB, REQUEST.v_TB, REQUEST.action, 0.3)
    plan = planner.plan(short, JointState(Q_READY), 0.0)
    before = single.plan(short, JointState(Q_READY), 0.0)
    assert plan.feasible and before.feasible
    assert plan.q_wind is None and np.isnan(plan.t_swing)
    assert plan.wind_up_reason.startswith("too late: the wind-up stroke needs 0.47")
    assert before.wind_up_reason == "disabled"
    assert plan.roll == before.roll == pytest.approx(np.deg2rad(-15.0))
    assert plan.t_hit == before.t_hit
    times = np.linspace(0.0, before.trajectory.t_end, 200)
    np.testing.assert_allclose(
        plan.trajectory.positions(times), before.trajectory.positions(times), atol=1e-12
    )
    # A request that nothing plans is rejected with the single segment's reason, as before.
    sooner = StrokeRequest(REQUEST.p_TB, REQUEST.v_TB, REQUEST.action, 0.1)
    rejected = planner.plan(sooner, JointState(Q_READY), 0.0)
    assert not rejected.feasible
    assert rejected.reason == single.plan(sooner, JointState(Q_READY), 0.0).reason
    assert rejected.reason.startswith("too late: the hit needs")


def _refinements(planner: StrokePlanner, seed: int, n: int) -> tuple[int, int, int]:
    """(first plans, of them wind-ups, refinements accepted) on n realistic-world serves with
    uniform actions: a plan 0.8 s before the hit from the ready pose, then, 0.25 s before the
    hit, the hit point moved by 2 cm in the hitting plane (a random direction) and the hit time
    by 15 ms (a random sign), planned from the commanded state then."""
    rng = np.random.default_rng(seed)
    balls = make_scenario("serve", physics="realistic").sample(rng, n)
    hit = np.asarray(balls.hit_state)
    actions = np.stack(
        [rng.uniform(*ALPHA_RANGE, n), rng.uniform(*BETA_RANGE, n), rng.uniform(*SPEED_RANGE, n)],
        axis=1,
    )
    angle, sign = rng.uniform(0.0, 2.0 * np.pi, n), rng.choice([-1.0, 1.0], n)
    lead, t_re = 0.8, 0.8 - 0.25
    firsts = winds = accepted = 0
    for i in range(n):
        first = planner.plan(
            StrokeRequest(hit[i, :3], hit[i, 3:6], actions[i], lead), JointState(Q_READY), 0.0
        )
        if not first.feasible:
            continue
        firsts += 1
        winds += first.q_wind is not None
        p = hit[i, :3] + 0.02 * np.array([0.0, np.cos(angle[i]), np.sin(angle[i])])
        refined = StrokeRequest(p, hit[i, 3:6], actions[i], lead + 0.015 * sign[i])
        start = first.trajectory.sample(t_re)
        second = planner.plan(refined, start, t_re, first.q_hit)
        if second.feasible:
            accepted += 1
            assert second.t_hit == pytest.approx(refined.t_hit, abs=1e-9)
            np.testing.assert_allclose(second.trajectory.sample(t_re).q, start.q, atol=1e-9)
    return firsts, winds, accepted


def test_a_late_refinement_is_accepted_with_the_wind_up_and_often_rejected_without(planner, single):
    """Measured on these 80 serves (seeds 1, 2): 78 first plans either way, 76 of them
    wind-ups; the refinement accepted 75 times with the wind-up (0.96) and 51 times without
    (0.65). benchmarks/planning.py measures the same on 200 balls per scenario and world."""
    with_wind = [_refinements(planner, seed, 40) for seed in (1, 2)]
    without = [_refinements(single, seed, 40) for seed in (1, 2)]
    firsts, winds, accepted = np.sum(with_wind, axis=0)
    firsts_single, winds_single, accepted_single = np.sum(without, axis=0)
    assert firsts == firsts_single >= 75 and winds_single == 0
    assert winds >= 0.9 * firsts
    assert accepted >= 0.9 * firsts
    assert accepted_single <= 0.75 * firsts
    assert accepted - accepted_single >= 0.2 * firsts


def test_wind_up_settings_are_checked():
    for bad in (
        {"swing_min_s": 0.0},
        {"swing_min_s": float("nan")},
        {"swing_margin_s": -0.01},
        {"swing_accel_fraction": 1.0},
        {"swing_accel_fraction": -0.1},
    ):
        with pytest.raises(ValueError):
            PlannerConfig(**bad)
