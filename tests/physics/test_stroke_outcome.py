import numpy as np
import pytest

from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.racket import racket_rotation, racket_state_at_hit
from ttdrake.physics.simulate import trajectories
from ttdrake.physics.stroke import stroke_outcome, stroke_outcome_from_action
from ttdrake.physics.table import BALL_RADIUS

HIT = np.array([-0.2, 0.05, 0.25, -4.0, 0.3, 1.0, 0.0, 0.0, 0.0])


def random_strokes(n, seed=0):
    rng = np.random.default_rng(seed)
    hs = np.tile(HIT, (n, 1))
    hs[:, 1] += rng.uniform(-0.3, 0.3, n)
    hs[:, 2] += rng.uniform(-0.1, 0.2, n)
    hs[:, 3:6] += rng.normal(0.0, [0.8, 0.4, 0.8], (n, 3))
    hs[:, 6:9] = rng.normal(0.0, 40.0, (n, 3))
    act = np.column_stack(
        [rng.uniform(-0.35, 0.35, n), rng.uniform(-0.52, 0.52, n), rng.uniform(0.0, 2.0, n)]
    )
    return hs, act


@pytest.mark.parametrize("bounce", ["paper", "realistic"])
def test_batch_equals_single_ball(bounce):
    cfg = PhysicsConfig.named(bounce)
    hs, act = random_strokes(64, seed=1)
    batch = stroke_outcome_from_action(hs, act, 2.2, cfg)
    assert batch.hit.all()
    for i in range(0, 64, 7):
        one = stroke_outcome_from_action(hs[i], act[i], 2.2, cfg)
        np.testing.assert_array_equal(one.landing_point[0], batch.landing_point[i])
        assert one.height[0] == batch.height[i]
        assert one.landed_opponent[0] == batch.landed_opponent[i]
    flags = np.column_stack(
        [batch.landed_opponent, batch.landed_own, batch.landed_out, batch.net, batch.never]
    )
    np.testing.assert_array_equal(flags.sum(axis=1), 1)  # exactly one outcome per hit ball


def test_paper_racket_bounce_in_the_stroke():
    # Paper's elastic racket: the outgoing normal velocity is 2 v_R.n - v_b.n just after contact.
    act = np.array([0.1, 0.2, 1.5])
    p_R, R, v_R = racket_state_at_hit(HIT[:3], HIT[3:6], act, BALL_RADIUS)
    n = R[:, 0]
    v_out = HIT[3:6] + 2.0 * (np.dot(v_R, n) - np.dot(HIT[3:6], n)) * n
    # The returned ball's flight from that velocity must land where stroke_outcome says.
    out = stroke_outcome_from_action(HIT, act, 2.0)
    _, traj = trajectories(np.r_[HIT[:3], v_out, HIT[6:]], 1.5, 1e-3, PhysicsConfig())
    z = traj[:, 0, 2]
    k = np.flatnonzero((z[:-1] >= BALL_RADIUS) & (z[1:] < BALL_RADIUS))[0]
    assert np.linalg.norm(traj[k, 0, :2] - out.landing_point[0]) < 0.01  # within one 1 ms step


def test_height_is_taken_halfway_to_the_goal():
    act = np.array([0.0, 0.2, 0.8])
    goal_x = 2.3
    out = stroke_outcome_from_action(HIT, act, goal_x)
    assert out.returned[0]
    p_R, R, v_R = racket_state_at_hit(HIT[:3], HIT[3:6], act, BALL_RADIUS)
    n = R[:, 0]
    v_out = HIT[3:6] + 2.0 * (np.dot(v_R, n) - np.dot(HIT[3:6], n)) * n
    _, traj = trajectories(np.r_[HIT[:3], v_out, HIT[6:]], 1.0, 1e-4, PhysicsConfig(step=1e-4))
    x_mid = 0.5 * (HIT[0] + goal_x)
    k = np.flatnonzero(traj[:, 0, 0] >= x_mid)[0]
    assert out.height[0] == pytest.approx(traj[k, 0, 2], abs=1e-3)


def test_ball_outside_the_blade_is_missed_and_lands_behind():
    R = racket_rotation(0.0, 0.0, 0.0)
    ball = HIT.copy()
    for offset, hit in ((0.07, True), (0.085, False)):  # blade half-width 75 mm along y_R
        p_R = ball[:3] - np.array([BALL_RADIUS, offset, 0.0])
        out = stroke_outcome(ball, p_R, R, np.zeros(3), 2.0)
        assert out.hit[0] == hit
    assert out.landing_point[0, 0] < -0.2  # the missed ball flies on towards the robot
    assert not out.returned[0] and np.isnan(out.contact_point[0]).all()


def test_flags_net_own_half_out():
    cfg = PhysicsConfig()
    # Flat and slow: into the robot's own half; a little open and fast: the net; wide open: out.
    cases = {
        "own": np.array([0.0, 0.0, 0.8]),
        "net": np.array([0.0, 0.2, 1.6]),
        "out": np.array([0.0, 0.5, 2.0]),
    }
    ball = np.array([-0.2, 0.0, 0.15, -3.0, 0.0, -0.5, 0.0, 0.0, 0.0])
    results = {k: stroke_outcome_from_action(ball, a, 2.0, cfg) for k, a in cases.items()}
    assert results["own"].landed_own[0]
    assert results["net"].net[0] and results["net"].landing_point[0, 0] == pytest.approx(1.37)
    assert results["out"].landed_out[0] and results["out"].landing_point[0, 0] > 2.74


def test_bad_input_is_named():
    act = np.array([0.0, 0.1, 1.0])
    bad = HIT.copy()
    bad[4] = np.nan
    with pytest.raises(ValueError, match="hit state"):
        stroke_outcome_from_action(bad, act, 2.0)
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        stroke_outcome_from_action(HIT, np.zeros(4), 2.0)
    inside = HIT.copy()
    inside[:3] = (1.0, 0.0, 0.01)
    with pytest.raises(ValueError, match="inside the table"):
        stroke_outcome_from_action(inside, act, 2.0)
    with pytest.raises(ValueError, match="not a rotation"):
        stroke_outcome(HIT, HIT[:3], 2.0 * np.eye(3), np.zeros(3), 2.0)
    with pytest.raises(ValueError, match="goal_x"):
        stroke_outcome_from_action(HIT, act, np.inf)


@pytest.mark.parametrize("bounce", ["paper", "realistic"])
def test_return_outcome_of_the_ball_after_the_contact_equals_the_stroke_outcome(bounce):
    """The closed loop scores a return from the ball's state after the contact; that must give
    the landing, h and flags of the one-step environment's stroke outcome exactly."""
    from ttdrake.physics.racket import racket_state_at_hit
    from ttdrake.physics.simulate import advance
    from ttdrake.physics.stroke import return_outcome

    cfg = PhysicsConfig.named(bounce)
    rng = np.random.default_rng(5)
    for _ in range(8):
        s = np.array(
            [
                -0.2,
                rng.uniform(-0.3, 0.3),
                rng.uniform(0.1, 0.4),
                -5.0,
                0.3,
                0.5,
                *rng.uniform(-40, 40, 3),
            ]
        )
        a = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.5, 0.5), rng.uniform(0.3, 2.0)])
        want = stroke_outcome_from_action(s[None], a[None], 2.2, cfg)
        racket = racket_state_at_hit(s[:3], s[3:6], a, 0.02)
        after, _, contacts = advance(s, 1e-3, cfg, racket)  # the contact is at t = 0
        assert contacts >= 1
        z_max = max(s[2], after[2])
        for _ in range(29):  # 30 ms on: the monitor of the closed loop samples every 1 ms
            after, _, _ = advance(after, 1e-3, cfg)
            z_max = max(z_max, after[2])
        got = return_outcome(after, True, s[0], 2.2, cfg, z_max_before=z_max)
        np.testing.assert_allclose(got.landing_point, want.landing_point, atol=1e-9)
        # h: exact where the ball gets halfway to the goal; else its highest point, which the
        # 1 ms samples between the contact and the state given find to g (1 ms)^2 / 8
        np.testing.assert_allclose(got.height, want.height, atol=2e-6)
        for flag in ("net", "landed_opponent", "landed_own", "landed_out", "never"):
            assert bool(getattr(got, flag)[0]) == bool(getattr(want, flag)[0])
