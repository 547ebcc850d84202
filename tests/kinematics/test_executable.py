"""Re-planning at the nearest executable action (ttdrake.kinematics.executable)."""

from __future__ import annotations

import numpy as np
import pytest

from ttdrake.kinematics.executable import (
    MAX_SCREENS,
    SPEED_TOL,
    nearest_executable,
    neutral_face,
    search_executable,
)
from ttdrake.kinematics.planner import StrokePlanner, StrokeRequest, racket_target
from ttdrake.kinematics.robot import Q_READY
from ttdrake.kinematics.trajectory import JointState

START = JointState(Q_READY)
LEAD = 0.45  # s, the one-step problem's default plan lead

# A realistic-bounce serve at the hitting plane (ttdrake.scenarios "serve", seed 0, ball 0,
# rounded), and a face tilted up 20 deg: at 2 m/s too late by about 0.22 s from the ready pose.
P_BALL = np.array([-0.2, -0.116, 0.183])
V_BALL = np.array([-2.28, 0.12, -1.04])
ANGLES = np.deg2rad([15.0, 20.0])


def _request(speed: float, p=P_BALL, angles=ANGLES) -> StrokeRequest:
    return StrokeRequest(p, V_BALL, np.array([angles[0], angles[1], speed]), LEAD)


@pytest.fixture(scope="module")
def planner():
    return StrokePlanner()


def test_too_late_at_2_mps_is_planned_at_the_largest_feasible_speed(planner):
    asked = _request(2.0)
    first = planner.plan(asked, START, 0.0)
    assert not first.feasible and first.reason.startswith("too late")
    search = search_executable(planner, asked, START, 0.0)
    plan = search.plan
    assert plan.feasible and search.plans <= 6 and search.screens <= MAX_SCREENS
    alpha, beta, speed = plan.request.action
    np.testing.assert_array_equal([alpha, beta], ANGLES)  # the speed is the lever
    assert 0.5 < speed < 2.0 - SPEED_TOL
    # It passes every check of the planner, and the hit is the executed action's hit.
    assert planner.check(plan.trajectory) == ""
    s = plan.trajectory.sample(plan.t_hit)
    target = racket_target(plan.request, plan.roll)
    X = planner.model.X_TR(s.q)
    np.testing.assert_allclose(X.translation(), target.X_TR.translation(), atol=1e-6)
    np.testing.assert_allclose(
        X.rotation().matrix()[:, 0], target.X_TR.rotation().matrix()[:, 0], atol=1e-6
    )
    V = planner.model.racket_spatial_velocity(s.q, s.qd)
    np.testing.assert_allclose(V[3:], [speed, 0.0, 0.0], atol=1e-6)
    assert plan.t_hit == pytest.approx(LEAD, abs=1e-6)
    # The largest feasible speed to the bisection's tolerance: a plan just above is rejected.
    above = planner.plan(_request(speed + SPEED_TOL), START, 0.0)
    assert not above.feasible and above.reason.startswith("too late")
    assert planner.plan(_request(speed), START, 0.0).feasible
    # nearest_executable is the same search.
    again = nearest_executable(planner, asked, START, 0.0)
    np.testing.assert_array_equal(again.request.action, plan.request.action)


def test_an_accepted_request_is_returned_unchanged(planner):
    asked = _request(0.8)
    direct = planner.plan(asked, START, 0.0)
    assert direct.feasible
    search = search_executable(planner, asked, START, 0.0)
    assert search.plans == 1 and search.screens == 0
    assert search.plan.request is asked
    np.testing.assert_array_equal(search.plan.q_hit, direct.q_hit)
    assert search.plan.roll == direct.roll


def test_an_unreachable_request_is_rejected_with_its_reason(planner):
    far = _request(1.0, p=np.array([-0.2, 1.6, 0.3]))  # 1.6 m to the side: out of reach
    direct = planner.plan(far, START, 0.0)
    search = search_executable(planner, far, START, 0.0)
    assert not search.plan.feasible
    assert search.plan.reason == direct.reason and direct.reason.startswith("unreachable")
    # The pose is what fails: no speed is tried, only the angles (one screen per pull).
    assert direct.pose_rejected
    assert search.plans == 1 and search.screens == 4


def test_angles_are_pulled_towards_the_ready_face_only_when_no_speed_passes(planner):
    """A face the arm reaches at no speed in time (screens fail at every speed) is pulled
    towards the ready pose's face; the executed angles lie on that segment."""
    a0, b0 = neutral_face(planner)
    n = planner.model.X_TR(Q_READY).rotation().matrix()[:, 0]
    np.testing.assert_allclose(
        [np.cos(b0) * np.cos(a0), np.cos(b0) * np.sin(a0), np.sin(b0)], n, atol=1e-12
    )
    # Serve seed 0, ball 7 (rounded): the face (-17, 28.7) deg has no feasible speed.
    p = np.array([-0.2, 0.192, 0.062])
    v = np.array([-2.2, 0.25, -1.7])
    angles = np.deg2rad([-17.0, 28.7])
    asked = StrokeRequest(p, v, np.array([*angles, 2.0]), LEAD)
    for s in np.linspace(0.0, 2.0, 9):
        assert not planner.plan(
            StrokeRequest(p, v, np.array([*angles, s]), LEAD), START, 0
        ).feasible
    plan = nearest_executable(planner, asked, START, 0.0)
    assert plan.feasible and planner.check(plan.trajectory) == ""
    alpha, beta, _ = plan.request.action
    t = (alpha - angles[0]) / (a0 - angles[0])
    assert 0.0 < t <= 1.0 + 1e-12
    assert beta == pytest.approx(angles[1] + t * (b0 - angles[1]), abs=1e-12)


def test_the_hit_screen_is_a_necessary_condition_of_a_plan(planner):
    from ttdrake.physics.racket import ALPHA_RANGE, BETA_RANGE, SPEED_RANGE

    rng = np.random.default_rng(4)
    for _ in range(30):
        p = P_BALL + np.array([0.0, rng.uniform(-0.3, 0.3), rng.uniform(-0.05, 0.2)])
        angles = np.array([rng.uniform(*ALPHA_RANGE), rng.uniform(*BETA_RANGE)])
        request = _request(rng.uniform(*SPEED_RANGE), p=p, angles=angles)
        plan = planner.plan(request, START, 0.0)
        screen = planner.screen_hit(request, START, 0.0)
        assert screen.passed or not plan.feasible
        assert screen.passed == (screen.reason == "")
        if not screen.passed:
            assert screen.reason == plan.reason
