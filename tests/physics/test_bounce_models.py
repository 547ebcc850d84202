import numpy as np
import pytest
import reference_physics as ref

from ttdrake.physics import engine
from ttdrake.physics.bounce import (
    PAPER,
    REALISTIC,
    SHELL_INERTIA_FACTOR,
    ContactParams,
    bounce_model,
    impact,
    table_bounce,
)
from ttdrake.physics.table import BALL_RADIUS

R = BALL_RADIUS


def random_unit(rng, n):
    u = rng.normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def test_paper_table_bounce_flips_vz_and_conserves_speed():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(50, 3))
    v[:, 2] = -np.abs(v[:, 2])
    w = rng.normal(scale=50.0, size=(50, 3))
    v2, w2 = table_bounce(v, w, PAPER)
    np.testing.assert_allclose(v2[:, :2], v[:, :2])
    np.testing.assert_allclose(v2[:, 2], -v[:, 2])
    np.testing.assert_allclose(np.linalg.norm(v2, axis=1), np.linalg.norm(v, axis=1))
    np.testing.assert_allclose(w2, w)


def test_racket_at_rest_reflects_the_normal_component():
    rng = np.random.default_rng(1)
    n = random_unit(rng, 40)
    v = rng.normal(size=(40, 3)) * 4.0
    v -= (np.abs(np.sum(v * n, axis=1)) + 0.5)[:, None] * n  # approaching
    v2, _ = impact(v, np.zeros_like(v), n, np.zeros_like(v), PAPER.racket)
    np.testing.assert_allclose(v2, v - 2.0 * np.sum(v * n, axis=1)[:, None] * n, atol=1e-12)


def test_moving_racket_adds_twice_its_normal_speed():
    rng = np.random.default_rng(2)
    n = random_unit(rng, 40)
    v_r = rng.normal(size=(40, 3))
    v = v_r - (1.0 + rng.random(40))[:, None] * n * 3.0
    v2, _ = impact(v, np.zeros_like(v), n, v_r, PAPER.racket)
    vn, vrn, v2n = (np.sum(x * n, axis=1) for x in (v, v_r, v2))
    np.testing.assert_allclose(v2n, 2.0 * vrn - vn, atol=1e-12)
    np.testing.assert_allclose(v2 - v2n[:, None] * n, v - vn[:, None] * n, atol=1e-12)


def test_rolling_regime_stops_slip_and_sliding_regime_uses_full_friction():
    n = np.array([0.0, 0.0, 1.0])
    e, mu = REALISTIC.table.restitution, REALISTIC.table.friction
    # Slow tangential speed, steep impact: the friction cone holds, the contact point rolls.
    v, w = np.array([0.5, 0.0, -3.0]), np.array([0.0, 0.0, 0.0])
    v2, w2 = table_bounce(v, w, REALISTIC)
    slip_after = v2[:2] + np.cross(w2, -R * n)[:2]
    np.testing.assert_allclose(slip_after, 0.0, atol=1e-12)
    assert v2[2] == pytest.approx(e * 3.0)
    # Fast and flat: the ball slides; tangential impulse mu (1 + e) |v_z|.
    v, w = np.array([6.0, 0.0, -1.0]), np.zeros(3)
    v2, w2 = table_bounce(v, w, REALISTIC)
    assert v2[0] == pytest.approx(6.0 - mu * (1.0 + e) * 1.0)
    # The friction's torque spins the ball forwards (topspin for +x motion: w along +y).
    assert w2[1] == pytest.approx(mu * (1.0 + e) / (SHELL_INERTIA_FACTOR * R))


def test_realistic_impacts_never_create_energy():
    rng = np.random.default_rng(4)
    m, k = 1.0, SHELL_INERTIA_FACTOR
    v = rng.normal(size=(500, 3)) * 4.0
    v[:, 2] = -np.abs(v[:, 2]) - 0.1
    w = rng.normal(scale=80.0, size=(500, 3))
    v2, w2 = table_bounce(v, w, REALISTIC)

    def energy(v, w):
        return 0.5 * m * np.sum(v**2, axis=1) + 0.5 * k * m * R**2 * np.sum(w**2, axis=1)

    assert np.all(energy(v2, w2) <= energy(v, w) + 1e-9)


def test_compiled_impact_equals_the_numpy_oracle():
    rng = np.random.default_rng(5)
    for contact in (REALISTIC.table, REALISTIC.racket, PAPER.racket):
        for _ in range(50):
            n = random_unit(rng, 1)[0]
            vs = rng.normal(size=3)
            v = vs - (0.2 + rng.random()) * 3.0 * n + rng.normal(size=3)
            if np.dot(v - vs, n) >= 0:
                continue
            w = rng.normal(scale=60.0, size=3)
            v_ref, w_ref = ref.impact(v, w, n, vs, contact)
            v_c, w_c = v.copy(), w.copy()
            engine.impact(
                v_c, w_c, n, vs, contact.restitution, contact.friction, SHELL_INERTIA_FACTOR, R
            )
            np.testing.assert_allclose(v_c, v_ref, atol=1e-12)
            np.testing.assert_allclose(w_c, w_ref, atol=1e-9)


def test_bad_parameters_and_names_are_rejected():
    with pytest.raises(ValueError, match="restitution"):
        ContactParams(restitution=1.2, friction=0.1)
    with pytest.raises(ValueError, match="friction"):
        ContactParams(restitution=0.9, friction=float("nan"))
    with pytest.raises(ValueError, match="unknown bounce model"):
        bounce_model("rubbery")
    with pytest.raises(ValueError, match="does not approach"):
        table_bounce(np.array([1.0, 0.0, 2.0]), np.zeros(3), PAPER)
