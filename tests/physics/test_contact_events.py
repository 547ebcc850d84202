import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ttdrake.physics import engine
from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.flight import FlightParams, acceleration
from ttdrake.physics.simulate import advance, fly_to_plane
from ttdrake.physics.table import BALL_RADIUS

LAUNCH = np.array([2.6, 0.3, 0.35, -5.5, -0.4, -0.8, 5.0, -40.0, 20.0])


def first_bounce(step, bounce="paper"):
    cfg = PhysicsConfig.named(bounce, step=step)
    arrival = fly_to_plane(LAUNCH, -0.2, cfg)
    return arrival.first_bounce[0], arrival


def test_bounce_point_does_not_depend_on_the_step():
    ref, _ = first_bounce(1e-4)
    for step in (5e-4, 1e-3, 2e-3, 5e-3, 1e-2):
        p, _ = first_bounce(step)
        assert np.linalg.norm(p - ref) < 1e-5, (step, p - ref)  # 0.01 mm
    assert ref[2] == pytest.approx(BALL_RADIUS, abs=1e-12)


def test_bounce_point_matches_an_independent_high_accuracy_solver():
    flight = FlightParams()
    w = LAUNCH[6:]

    def rhs(_t, y):
        return np.r_[y[3:], acceleration(y[3:], w, flight)]

    def touch(_t, y):
        return y[2] - BALL_RADIUS

    touch.terminal, touch.direction = True, -1
    sol = solve_ivp(rhs, (0, 2), LAUNCH[:6], events=touch, rtol=1e-12, atol=1e-14, method="DOP853")
    p_ref = sol.y_events[0][0][:3]
    p, _ = first_bounce(1e-3)
    assert np.linalg.norm(p - p_ref) < 1e-6


def test_a_low_ball_is_caught_by_the_net():
    cfg = PhysicsConfig()
    low = np.array([2.5, 0.0, 0.12, -6.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    arrival = fly_to_plane(low, -0.2, cfg)
    assert arrival.touched_net[0]
    high = low.copy()
    high[2], high[5] = 0.35, 1.0
    assert not fly_to_plane(high, -0.2, cfg).touched_net[0]


def test_static_racket_contact_is_one_radius_from_the_plane():
    cfg = PhysicsConfig()
    n = np.array([np.cos(0.3), 0.0, np.sin(0.3)])
    R = np.column_stack([n, [0.0, 1.0, 0.0], np.cross(n, [0.0, 1.0, 0.0])])
    p_R = np.array([-0.2, 0.0, 0.3])
    ball = np.array([0.3, 0.0, 0.4, -5.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    s, status, contacts = advance(ball, 0.3, cfg, (p_R, R, np.zeros(3)))
    assert contacts == 1 and status == engine.STATUS_TIME
    assert s[3] > 0.0  # reflected back towards the opponent


def test_ball_comes_to_rest_with_restitution_below_one():
    cfg = PhysicsConfig.named("realistic")
    s = np.array([1.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    status = engine.STATUS_TIME
    for _ in range(200):
        s, status, _ = advance(s, 0.05, cfg)
        if status == engine.STATUS_REST:
            break
    assert status == engine.STATUS_REST
    assert s[2] == pytest.approx(BALL_RADIUS, abs=1e-9) and np.all(s[3:6] == 0.0)


def test_ball_off_the_table_falls_to_the_floor():
    cfg = PhysicsConfig()
    s = np.array([-0.3, 0.0, 0.3, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    arrival = fly_to_plane(s, -0.9, cfg)
    assert arrival.table_bounces[0] == 0 and arrival.arrived[0]
    assert arrival.state[0, 2] < 0.0  # below the table surface


def test_locator_survives_a_start_just_below_the_plane():
    # A ball resting a hair (below EPS_G) under the table plane with a tiny upward speed: the
    # regula-falsi bracket starts with equal values; the engine must not divide by zero.
    cfg = PhysicsConfig.named("realistic")
    s = np.array([1.0, 0.0, BALL_RADIUS - 5e-10, 0.3, 0.0, 1e-9, 0.0, 0.0, 0.0])
    out, status, _ = advance(s, 0.01, cfg)
    assert np.isfinite(out).all()


def test_locator_survives_a_recorded_degenerate_serve():
    # A serve on which the locator once divided by zero (realistic bounces, found while building
    # the serve scenario): it must fly without raising, and leave its neighbours undisturbed.
    bad = np.array(
        [
            2.8056237744247863,
            -0.3047232218605579,
            0.23606776638211824,
            -3.865754653615813,
            0.38833126960421593,
            -0.48142336014210074,
            14.074180714439755,
            45.041338094009376,
            61.18918749393188,
        ]
    )
    cfg = PhysicsConfig.named("realistic")
    good = np.array([2.9, 0.1, 0.3, -6.0, 0.0, 0.5, 0.0, 0.0, 0.0])
    both = fly_to_plane(np.vstack([good, bad]), -0.2, cfg)
    alone = fly_to_plane(good, -0.2, cfg)
    np.testing.assert_array_equal(both.state[0], alone.state[0])
    assert np.isfinite(both.state).all()
