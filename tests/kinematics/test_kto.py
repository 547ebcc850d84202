"""KinematicTrajectoryOptimization backend: exact targets, limits, failures, a full stroke."""

from __future__ import annotations

import numpy as np
import pytest

from ttdrake.kinematics.kto import KtoBackend
from ttdrake.kinematics.planner import PlannerConfig, StrokePlanner, StrokeRequest
from ttdrake.kinematics.robot import Q_MAX, Q_MIN, Q_READY, QD_MAX, QDD_MAX, build_robot_model
from ttdrake.kinematics.trajectory import JointState, JointTrajectory, TrajectoryError

Q_HIT = Q_READY + np.array([0.3, 0.1, 0.4, 0.2, -0.2, 0.3])  # rad
QD_HIT = np.array([1.0, 0.3, 2.0, 0.0, 0.0, 0.5])  # rad/s
REQUEST = StrokeRequest(
    np.array([-0.2, 0.1, 0.3]), np.array([-5.0, 0.3, 0.5]), np.array([0.1, 0.15, 1.2]), 1.0
)


@pytest.fixture(scope="module")
def backend():
    return KtoBackend()


@pytest.fixture(scope="module")
def model():
    return build_robot_model()


def test_fixed_duration_segment_reaches_the_target_exactly(backend):
    seg = backend.to_state(JointState(Q_READY), JointState(Q_HIT, QD_HIT), minimum_duration=0.7)
    assert seg.duration == pytest.approx(0.7, abs=1e-12)
    q, qd, qdd = seg.evaluate(np.array([0.0, 0.7]))
    np.testing.assert_allclose(q[0], Q_READY, atol=1e-9)
    np.testing.assert_allclose(qd[0], 0.0, atol=1e-9)
    np.testing.assert_allclose(qdd[0], 0.0, atol=1e-7)
    np.testing.assert_allclose(q[1], Q_HIT, atol=1e-9)
    np.testing.assert_allclose(qd[1], QD_HIT, atol=1e-9)
    np.testing.assert_allclose(qdd[1], 0.0, atol=1e-7)
    np.testing.assert_allclose(seg.end.q, Q_HIT, atol=1e-9)


def test_segments_chain_within_limits_on_the_4ms_grid(backend):
    hit = backend.to_state(JointState(Q_READY), JointState(Q_HIT, QD_HIT), minimum_duration=0.7)
    rest = backend.to_rest(JointState(Q_HIT, QD_HIT))
    back = backend.to_state(JointState(rest.end.q), JointState(Q_READY))
    np.testing.assert_allclose(rest.end.qd, 0.0, atol=1e-7)
    np.testing.assert_allclose(back.end.q, Q_READY, atol=1e-7)
    traj = JointTrajectory(0.0, [hit, rest, back])
    assert traj.segment_end_time(0) == pytest.approx(0.7, abs=1e-12)
    q, qd, qdd = traj.sample_many(np.arange(0.0, traj.t_end + 0.004, 0.004))
    assert np.all(q >= Q_MIN) and np.all(q <= Q_MAX)
    assert np.all(np.abs(qd) <= QD_MAX + 1e-9)
    assert np.all(np.abs(qdd) <= QDD_MAX + 1e-6)
    # The follow-through brakes A3 (2 rad/s) at 0.98 of 31.4 rad/s^2: at least 65 ms.
    assert rest.duration >= 2.0 / (0.98 * QDD_MAX[2]) - 1e-9


def test_impossible_fixed_duration_raises(backend):
    far = JointState(Q_READY + np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0]))
    # A2 at 6.9 rad/s^2 needs at least 2 sqrt(1 / 6.9) = 0.76 s for 1 rad, rest to rest.
    with pytest.raises(TrajectoryError, match="KTO in exactly 0.300 s"):
        backend.to_state(JointState(Q_READY), far, minimum_duration=0.3)


def test_unknown_backend_name_is_rejected(model):
    with pytest.raises(ValueError, match="trajectory_backend"):
        StrokePlanner(model, PlannerConfig(trajectory_backend="reflexxes"))


def test_kto_stroke_hits_the_racket_target_at_the_hit_time(model):
    kto = StrokePlanner(model, PlannerConfig(trajectory_backend="kto"))
    ruckig = StrokePlanner(model)
    plan = kto.plan(REQUEST, JointState(Q_READY), 0.0)
    reference = ruckig.plan(REQUEST, JointState(Q_READY), 0.0)
    assert plan.feasible, plan.reason
    assert reference.feasible, reference.reason
    assert plan.t_hit == pytest.approx(REQUEST.t_hit, abs=1e-9)
    # Same target as the Ruckig plan (IK and hit velocity do not depend on the backend).
    np.testing.assert_allclose(plan.q_hit, reference.q_hit, atol=1e-12)
    np.testing.assert_allclose(plan.target.V_TR, reference.target.V_TR, atol=1e-12)
    s = plan.trajectory.sample(plan.t_hit)
    X = model.X_TR(s.q)
    np.testing.assert_allclose(X.translation(), reference.target.X_TR.translation(), atol=1e-6)
    V = model.racket_spatial_velocity(s.q, s.qd)
    np.testing.assert_allclose(V, reference.target.V_TR, atol=1e-6)
    end = plan.trajectory.sample(plan.trajectory.t_end + 0.1)
    np.testing.assert_allclose(end.q, Q_READY, atol=1e-7)
