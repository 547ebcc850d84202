"""The one KR6 description (ttdrake.kinematics.kr6) against the model files Drake loads and the
code that reads it: a constant changed in one place fails here."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from ttdrake.kinematics import analytic_ik, kr6
from ttdrake.models import model_path


def _urdf_joints() -> list[ET.Element]:
    root = ET.parse(model_path("kr6r900sixx.urdf")).getroot()
    joints = {j.get("name"): j for j in root.iter("joint")}
    return [joints[f"joint_a{i}"] for i in range(1, 7)]


def _floats(text: str) -> np.ndarray:
    return np.array([float(v) for v in text.split()])


def test_the_urdf_joint_table_and_limits_are_the_description():
    """Every revolute joint's origin (no rotation), axis, position and speed limit in
    models/kr6r900sixx.urdf equals kr6.JOINT_ORIGINS, JOINT_AXES, Q_MIN/Q_MAX, QD_MAX."""
    for i, joint in enumerate(_urdf_joints()):
        assert joint.get("type") == "revolute"
        origin = joint.find("origin")
        np.testing.assert_allclose(_floats(origin.get("xyz")), kr6.JOINT_ORIGINS[i], atol=0)
        np.testing.assert_allclose(_floats(origin.get("rpy", "0 0 0")), 0.0, atol=0)
        np.testing.assert_allclose(_floats(joint.find("axis").get("xyz")), kr6.JOINT_AXES[i])
        limit = joint.find("limit")
        assert float(limit.get("lower")) == pytest.approx(kr6.Q_MIN[i], abs=1e-12)
        assert float(limit.get("upper")) == pytest.approx(kr6.Q_MAX[i], abs=1e-12)
        assert float(limit.get("velocity")) == pytest.approx(kr6.QD_MAX[i], abs=1e-12)


def test_the_racket_weld_is_the_description():
    """models/racket.sdf's racket_centre in the flange frame link_6 is (R_6R, p_6R)."""
    from ttdrake.kinematics.robot import build_robot_model

    model = build_robot_model()
    rng = np.random.default_rng(3)
    for q in rng.uniform(kr6.Q_MIN, kr6.Q_MAX, (5, 6)):
        X_T6 = model.X_TF(q, "link_6")
        X_6R = X_T6.inverse().multiply(model.X_TF(q, "racket_centre"))
        np.testing.assert_allclose(X_6R.translation(), kr6.p_6R, atol=1e-12)
        np.testing.assert_allclose(X_6R.rotation().matrix(), kr6.R_6R, atol=1e-12)


def test_the_chain_is_the_plants_kinematics_and_the_closed_form_is_the_chain():
    """kr6.joint_chain's joint origins and flange orientation equal the MultibodyPlant's link
    frames (base frame K) at random joint angles; analytic_ik's closed form (its lengths read
    from the same table) equals the chain, and its inverse reproduces the angles."""
    from ttdrake.kinematics.robot import X_TK, build_robot_model

    model = build_robot_model()
    X_KT = X_TK.inverse()
    rng = np.random.default_rng(11)
    for q in rng.uniform(kr6.Q_MIN, kr6.Q_MAX, (40, 6)):
        origins, R_K6 = kr6.joint_chain(q)
        for i in range(6):
            X_KL = X_KT.multiply(model.X_TF(q, f"link_{i + 1}"))
            np.testing.assert_allclose(origins[i], X_KL.translation(), atol=1e-12)
        np.testing.assert_allclose(R_K6, X_KL.rotation().matrix(), atol=1e-12)
        R_closed, p_closed = analytic_ik.flange_pose(q)
        np.testing.assert_allclose(R_closed, R_K6, atol=1e-12)
        np.testing.assert_allclose(p_closed, origins[5], atol=1e-12)
        solutions = np.array(analytic_ik.inverse_flange(R_K6, origins[5]))
        wrapped = np.angle(np.exp(1j * (solutions - q)))  # the +-2 pi copies of A4 and A6
        assert np.min(np.max(np.abs(wrapped), axis=1)) < 1e-8


def test_every_consumer_reads_the_one_description():
    """The planner's, the RSI side's and the analytic IK's constants are the description's own
    arrays or values derived from them (not copies that could drift)."""
    from ttdrake.hardware import kr6_limits
    from ttdrake.kinematics import robot

    for name in ("Q_MIN", "Q_MAX", "QD_MAX", "QDD_MAX", "Q_READY", "p_6R", "R_6R"):
        assert getattr(robot, name) is getattr(kr6, name), name
    assert kr6_limits.Q_MIN is kr6.Q_MIN and kr6_limits.Q_MAX is kr6.Q_MAX
    assert kr6_limits.V_MAX is kr6.QD_MAX and kr6_limits.A_MAX is kr6.QDD_MAX
    np.testing.assert_array_equal(kr6_limits.WorkspaceFence().p_6R, kr6.p_6R)
    L = analytic_ik.lengths()
    assert [L.a1_z, L.a2_x, L.upper_arm, L.flange] == [0.4, 0.025, 0.455, 0.08]
    assert (L.forearm_x, L.forearm_z) == (0.42, 0.035)
