"""Table bounces next to the table's lines, in every copy of the estimation's flight step.

A ball landing near an end or side line has moved on by the horizontal speed times the step (3 cm
at 5 m/s and 150 fps, 20 cm at 25 fps) by the step's end. Whether it bounced must be decided at
the located contact point, as the physics engine does (the oracle here): a ball landing 1 cm
inside a line bounces even when the step ends off the table, and one landing 1 cm outside does
not even when the step ends over the table. Each case starts the step 2 % of a step before the
contact, the worst phase. The copies are ``reference_flight.step_with_bounce`` (the tests'
numpy references of the EKF and the hit prediction), ``kernels.step_with_bounce`` (compiled EKF,
hit prediction and search windows) and ``incoming.fly_incoming`` (the perception tests' ground
truth, flown by the engine itself: the check is that it reports the located contact).
"""

from __future__ import annotations

import numpy as np
import pytest
import reference_flight as rf
from references import predict_hit_reference

from ttdrake.estimation import kernels as kn
from ttdrake.estimation.camera_model import default_stereo_rig
from ttdrake.estimation.ekf import BallEKF
from ttdrake.estimation.hit_prediction import predict_hit
from ttdrake.estimation.triangulation import camera_rows
from ttdrake.physics import engine
from ttdrake.physics.bounce import REALISTIC
from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.flight import FlightParams
from ttdrake.physics.simulate import fly_to_plane
from ttdrake.physics.table import BALL_RADIUS, HIT_PLANE_X, TABLE_LENGTH, TABLE_WIDTH
from ttdrake.scenarios.incoming import fly_incoming

PARAMS = FlightParams()
CONFIG = PhysicsConfig(bounce=REALISTIC)
PRM = CONFIG.param_vector()
MODEL = kn.model_vector(PARAMS, REALISTIC)
SPEED = 5.0  # m/s, horizontal speed at the contact
V_DOWN = -2.0  # m/s, vertical speed at the contact
SPIN = np.array([0.0, 30.0, 5.0])  # rad/s, some topspin and sidespin
LEAD = 0.02  # the step starts this fraction of a step before the contact

# Each line: a point on it (x, y) and its outward unit normal in the table plane.
LINES = {
    "robot end": ((0.0, 0.3), (-1.0, 0.0)),
    "far end": ((TABLE_LENGTH, -0.3), (1.0, 0.0)),
    "left side": ((0.8, TABLE_WIDTH / 2.0), (0.0, 1.0)),
    "right side": ((2.0, -TABLE_WIDTH / 2.0), (0.0, -1.0)),
}
STEPS = (1.0 / 25.0, 1.0 / 150.0)  # s, camera frame periods
OFFSETS = (-0.10, -0.01, 0.01, 0.10)  # m from the line, < 0 inside the table


def _state_before(p_c: np.ndarray, v_c: np.ndarray, lead: float) -> tuple[np.ndarray, ...]:
    """The flight's (p, v) ``lead`` seconds before it reaches p_c with velocity v_c (RK4
    backwards in 50 steps: the forward step then meets p_c to round-off)."""
    p, v = tuple(p_c), tuple(v_c)
    for _ in range(50):
        p, v = rf.rk4(p, v, tuple(SPIN), -lead / 50, PARAMS)
    return np.array(p), np.array(v)


def _case(line: str, offset: float, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Start (p, v) of a ball meeting z = r at ``offset`` from the line's outside (moving out
    when it lands inside, in when it lands outside: the cases where the step's end point lies
    across the line) and the contact point p_c."""
    (x0, y0), (nx, ny) = LINES[line]
    n = np.array([nx, ny])
    p_c = np.array([x0 + offset * nx, y0 + offset * ny, BALL_RADIUS])
    v_h = SPEED * (n if offset < 0.0 else -n)
    p, v = _state_before(p_c, np.array([v_h[0], v_h[1], V_DOWN]), LEAD * dt)
    return p, v, p_c


def _engine(p: np.ndarray, v: np.ndarray, duration: float) -> tuple[bool, np.ndarray, float]:
    """The physics engine's answer: table contact?, state after ``duration`` and contact time."""
    s = np.r_[p, v, SPIN]
    rk = np.zeros(engine.RACKET_COLS)
    ev = engine.scene_events(PRM, False, np.zeros(3), rk)
    rec = np.full((ev.shape[0], 4), np.nan)
    out = np.zeros(engine.OUT_COLS)
    engine.fly(s, duration, 1e-3, PRM, ev, rk, rec, out)
    return bool(out[4] > 0), s, float(rec[0, 0])


CASES = [(line, off, dt) for line in LINES for off in OFFSETS for dt in STEPS]
IDS = [f"{line}-{100 * off:+.0f}cm-{round(1 / dt)}fps" for line, off, dt in CASES]


@pytest.mark.parametrize("line, offset, dt", CASES, ids=IDS)
def test_engine_oracle_bounces_inside_the_lines_only(line, offset, dt):
    p, v, _ = _case(line, offset, dt)
    bounced, _, t_c = _engine(p, v, dt)
    assert bounced == (offset < 0.0)
    if bounced:
        assert t_c == pytest.approx(LEAD * dt, abs=1e-9)


@pytest.mark.parametrize("line, offset, dt", CASES, ids=IDS)
def test_reference_flight_step_decides_at_the_contact_point(line, offset, dt):
    p, v, _ = _case(line, offset, dt)
    bounced, s_ref, t_c = _engine(p, v, dt)
    p1, v1, w1, tau = rf.step_with_bounce(tuple(p), tuple(v), tuple(SPIN), dt, PARAMS, REALISTIC)
    assert (tau is not None) == bounced
    if bounced:
        assert tau == pytest.approx(t_c, abs=1e-9)
    np.testing.assert_allclose(np.r_[p1, v1, w1], s_ref, rtol=0, atol=1e-7)


@pytest.mark.parametrize("line, offset, dt", CASES, ids=IDS)
def test_kernel_step_decides_at_the_contact_point(line, offset, dt):
    p, v, _ = _case(line, offset, dt)
    bounced, s_ref, t_c = _engine(p, v, dt)
    out = np.empty(9)
    tau = kn.step_with_bounce(*p, *v, *SPIN, dt, MODEL, out)
    assert (tau >= 0.0) == bounced
    if bounced:
        assert tau == pytest.approx(t_c, abs=1e-9)
    np.testing.assert_allclose(out, s_ref, rtol=0, atol=1e-7)


@pytest.mark.parametrize("line, offset, dt", CASES, ids=IDS)
def test_ground_truth_flight_decides_at_the_contact_point(line, offset, dt):
    p, v, p_c = _case(line, offset, dt)
    bounced, _, t_c = _engine(p, v, dt)
    world = PhysicsConfig(bounce=REALISTIC, step=dt)
    traj = fly_incoming(np.r_[p, v, SPIN], world, t_max=dt, plane_x=-100.0)  # one step
    assert (not np.isnan(traj.t_bounce)) == bounced
    if bounced:
        assert traj.t_bounce == pytest.approx(t_c, abs=1e-9)
        np.testing.assert_allclose(traj.state(traj.t_bounce)[0], p_c, atol=1e-8)


@pytest.mark.parametrize("offset", [-0.01, 0.01])
def test_ekf_prediction_bounces_at_the_robot_end_line(offset):
    dt = 1.0 / 150.0
    p, v, _ = _case("robot end", offset, dt)
    bounced, s_ref, _ = _engine(p, v, dt)
    ekf = BallEKF(PARAMS, REALISTIC)
    ekf.initialize(0.0, p, v, np.eye(3) * 1e-6)
    ekf.w = SPIN.copy()
    assert ekf.predict(dt) == bounced == (offset < 0.0)
    np.testing.assert_allclose(ekf.x, s_ref[:6], rtol=0, atol=1e-7)


def _landing_one_cm_inside_robot_end(lead_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Start (p, v) of a ball moving towards the robot that lands 1 cm inside its end line
    ``lead_s`` seconds later."""
    p_c = np.array([0.01, 0.2, BALL_RADIUS])
    return _state_before(p_c, np.array([-SPEED, 0.0, V_DOWN]), lead_s)


def test_hit_prediction_bounces_one_centimetre_inside_the_robot_end_line():
    # 30.1 ms before landing 1 cm inside the end line: the hit prediction's 5 ms steps end
    # 2.5 cm past the contact, off the table.
    p, v = _landing_one_cm_inside_robot_end(0.0301)
    arrival = fly_to_plane(np.r_[p, v, SPIN], HIT_PLANE_X, CONFIG)
    assert arrival.arrived[0] and arrival.table_bounces[0] == 1
    P = np.eye(6) * 1e-6
    for predict in (predict_hit, predict_hit_reference):
        hp = predict(0.0, np.r_[p, v], P, SPIN, PARAMS, REALISTIC)
        assert hp.valid
        np.testing.assert_allclose(hp.p_TB, arrival.state[0, :3], atol=2e-5)
        np.testing.assert_allclose(hp.v_TB, arrival.state[0, 3:6], atol=2e-4)
        assert hp.t_hit == pytest.approx(arrival.time[0], abs=1e-6)


def test_search_window_follows_the_bounce_at_the_robot_end_line():
    dt = 1.0 / 25.0
    rig = default_stereo_rig(640, 512)
    p, v, _ = _case("robot end", -0.10, dt)
    _, s_ref, _ = _engine(p, v, dt)
    out = np.empty((2, 3))
    P = np.eye(6) * 1e-6
    widths = np.array([float(cam.width) for cam in rig.cameras])
    assert kn.roi_windows(np.r_[p, v], SPIN.copy(), P, dt, MODEL, camera_rows(rig), widths, out)
    for c, cam in enumerate(rig.cameras):
        np.testing.assert_allclose(out[c, :2], cam.project(s_ref[:3]), atol=1e-3)


@pytest.mark.parametrize("x", [1.0, -0.05])  # over the table; just beyond the robot's end line
def test_an_estimate_just_below_the_ball_radius_bounces_over_the_table_only(x):
    """A measurement update can leave the estimate's centre just below z = r before a bounce;
    the next step must bounce at once (it flew through the table: a dropped track about once
    per 30 noisy flights), but not beside the table, where the ball falls past the edge."""
    dt = 1.0 / 150.0
    p, v = np.array([x, 0.2, BALL_RADIUS - 1e-3]), np.array([-SPEED, 0.0, V_DOWN])
    over = x > 0.0
    out = np.empty(9)
    tau = kn.step_with_bounce(*p, *v, *SPIN, dt, MODEL, out)
    assert (tau == 0.0) == over and (out[5] > 0.0) == over
    p_ref, v_ref, w_ref, tau_ref = rf.step_with_bounce(p, v, SPIN, dt, PARAMS, REALISTIC)
    assert (tau_ref == 0.0) == over
    np.testing.assert_allclose(out, np.r_[p_ref, v_ref, w_ref], rtol=0, atol=1e-12)
    ekf = BallEKF(PARAMS, REALISTIC)
    ekf.initialize(0.0, p, v, np.eye(3) * 1e-6)
    ekf.w = SPIN.copy()
    assert ekf.predict(dt) == over and (ekf.x[2] > p[2]) == over
    if over:  # it reaches the hitting plane above the table, as a bounced ball does
        for predict in (predict_hit, predict_hit_reference):
            hp = predict(0.0, np.r_[p, v], np.eye(6) * 1e-6, SPIN, PARAMS, REALISTIC)
            assert hp.valid and hp.p_TB[2] > BALL_RADIUS
