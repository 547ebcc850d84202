"""One source for the KR6's joint table: a joint origin changed in ``ttdrake.kinematics.kr6`` (the
forearm made 30 mm longer, in place) reaches the chain, the closed-form FK/IK, the RSI fence and
the emulator's flange pose, the MultibodyPlant (its URDF joints are written from the table when
it is loaded), the collision screen's compiled kernel and the stroke planner. Each is checked
against the changed table (equal) and, where it matters, against the old one (different), so a
consumer holding its own copy fails here. The racket mount reaches the fence and the plant the
same way (the plant welds the racket's centre at the description's mount when it is loaded; the
collision screen reads that weld); models/racket.sdf's own bracket frame is checked against the
description by tests/kinematics/test_kr6_description.py, for tools that load the file alone."""

from __future__ import annotations

import numpy as np
import pytest

from ttdrake.hardware import kr6_limits
from ttdrake.kinematics import analytic_ik, kr6
from ttdrake.kinematics.collision import CollisionScreen
from ttdrake.kinematics.planner import StrokePlanner, StrokeRequest
from ttdrake.kinematics.robot import Q_READY, X_TK, build_robot_model
from ttdrake.kinematics.trajectory import JointState

LONGER = 0.03  # m, added to the A4 -> wrist-centre length (0.420 m)
Q = np.random.default_rng(11).uniform(-1.2, 1.2, (8, 6))
REQUEST = StrokeRequest(
    np.array([-0.2, 0.1, 0.3]), np.array([-5.0, 0.3, 0.5]), np.array([0.1, 0.15, 1.2]), 1.0
)


@pytest.fixture
def changed():
    """The joint table and the racket mount, changed in place (every consumer holds these
    arrays), and restored after the test."""
    saved = kr6.JOINT_ORIGINS.copy(), kr6.p_6R.copy()
    before = [kr6.joint_chain(q)[0] for q in Q]
    kr6.JOINT_ORIGINS[4, 0] += LONGER
    kr6.p_6R[2] += 0.01
    try:
        yield before
    finally:
        kr6.JOINT_ORIGINS[:] = saved[0]
        kr6.p_6R[:] = saved[1]


def test_the_joint_table_reaches_every_consumer(changed):
    before = changed
    model = build_robot_model(with_table=False)
    X_KT = X_TK.inverse()
    for q, old in zip(Q, before, strict=True):
        origins, R_K6 = kr6.joint_chain(q)
        assert np.linalg.norm(origins[4] - old[4]) > 0.01  # the wrist centre moved
        # the closed form
        np.testing.assert_allclose(analytic_ik.wrist_centre(q), origins[4], atol=1e-12)
        R, p = analytic_ik.flange_pose(q)
        np.testing.assert_allclose(p, origins[5], atol=1e-12)
        branches = np.array(analytic_ik.inverse_flange(R, p))
        assert np.min(np.abs(np.angle(np.exp(1j * (branches - q)))).max(axis=1)) < 1e-9
        # the RSI fence and the emulator's flange pose
        points = kr6_limits.forward_kinematics(q)
        np.testing.assert_allclose(points["p_KW"], origins[4], atol=1e-12)
        np.testing.assert_allclose(kr6_limits.flange_pose(q)[0], origins[5], atol=1e-12)
        # the MultibodyPlant
        for i in range(6):
            p_K = X_KT.multiply(model.X_TF(q, f"link_{i + 1}")).translation()
            np.testing.assert_allclose(p_K, origins[i], atol=1e-12)


def test_the_racket_mount_reaches_the_fence_and_the_plant(changed):
    q = Q[0]
    origins, R_K6 = kr6.joint_chain(q)
    np.testing.assert_array_equal(kr6_limits.WorkspaceFence().p_6R, kr6.p_6R)
    expected = origins[5] + R_K6 @ kr6.p_6R
    np.testing.assert_allclose(kr6_limits.forward_kinematics(q)["p_KR"], expected, atol=1e-12)
    # the loaded plant: its racket centre in the flange frame is the changed mount
    model = build_robot_model(with_table=False)
    X_6R = model.X_TF(q, "link_6").inverse().multiply(model.X_TF(q, "racket_centre"))
    np.testing.assert_allclose(X_6R.translation(), kr6.p_6R, atol=1e-12)
    np.testing.assert_allclose(X_6R.rotation().matrix(), kr6.R_6R, atol=1e-12)
    assert abs(X_6R.translation()[2] - (kr6.p_6R[2] - 0.01)) > 0.009  # not the old mount


def test_the_collision_kernel_and_the_planner_follow(changed):
    model = build_robot_model()
    screen = CollisionScreen(model)  # checks its chain against the plant when built
    np.testing.assert_array_equal(screen._scene[2], kr6.JOINT_ORIGINS)
    # conservative on the changed arm: every configuration SceneGraph finds in collision has a
    # non-positive bound (with the old table in the kernel some would not)
    q = np.random.default_rng(5).uniform(kr6.Q_MIN, kr6.Q_MAX, (300, 6))
    bound = screen.lower_bound(q)
    colliding = [k for k in range(len(q)) if model.has_collisions(q[k])]
    assert colliding and np.all(bound[colliding] <= 0.0)
    # the planner reaches the racket target on the changed arm
    plan = StrokePlanner(model).plan(REQUEST, JointState(Q_READY), 0.0)
    assert plan.feasible, plan.reason
    s = plan.trajectory.sample(plan.t_hit)
    np.testing.assert_allclose(
        model.X_TR(s.q).translation(), plan.target.X_TR.translation(), atol=1e-4
    )
