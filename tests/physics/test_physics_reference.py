"""The library's ball physics (``flight.acceleration`` / ``rk4_step`` / ``integrate`` and
``bounce.impact`` / ``table_bounce``, array APIs over the compiled engine) against the independent
numpy oracle (``reference_physics``) on random inputs: equal to round-off (1e-12 of each row's
magnitude), batched and one ball at a time, with the oracle's broadcasting."""

from __future__ import annotations

import numpy as np
import pytest
import reference_physics as ref

from ttdrake.physics.bounce import (
    PAPER,
    REALISTIC,
    SHELL_INERTIA_FACTOR,
    ContactParams,
    impact,
    table_bounce,
)
from ttdrake.physics.flight import FlightParams, acceleration, integrate, rk4_step
from ttdrake.physics.table import BALL_RADIUS

N = 600  # random inputs per case
TOL = 1e-12  # relative to the row's magnitude
R = BALL_RADIUS
PARAMS = [
    FlightParams(),
    FlightParams(k_drag=0.0, k_magnus=0.0),
    FlightParams(k_drag=0.3, k_magnus=5e-3, gravity=9.7),
]
# Every surface of both models, and a grippy and a frictionless contact of our own.
CONTACTS = [getattr(m, s) for m in (PAPER, REALISTIC) for s in ("table", "racket", "net")] + [
    ContactParams(restitution=0.5, friction=0.8),
    ContactParams(restitution=0.0, friction=0.0),
]


def close(actual, expected, scale):
    """|actual - expected| <= TOL * scale, row by row (scale: (..., 1) or a number)."""
    actual, expected = np.asarray(actual), np.asarray(expected)
    assert actual.shape == expected.shape and actual.dtype == np.float64
    assert np.all(np.abs(actual - expected) <= TOL * np.maximum(scale, 1.0))


def norm(x):
    return np.linalg.norm(x, axis=-1, keepdims=True)


def flight_inputs(rng, n):
    """Rally-like and extreme states: speeds up to ~40 m/s, spins up to ~500 rad/s."""
    p = rng.normal(scale=2.0, size=(n, 3))
    v = rng.normal(size=(n, 3)) * rng.uniform(0.0, 20.0, size=(n, 1))
    w = rng.normal(size=(n, 3)) * rng.uniform(0.0, 250.0, size=(n, 1))
    v[:5] = 0.0  # at rest: |v| = 0 in the drag term
    return p, v, w


def impact_inputs(rng, n):
    """Approaching balls on random surfaces: normals, surface velocities, slips from tiny
    (rolling) to fast (sliding), and a few head-on impacts without spin (zero slip)."""
    nrm = rng.normal(size=(n, 3))
    nrm /= norm(nrm)
    vs = rng.normal(scale=3.0, size=(n, 3))
    u = rng.normal(size=(n, 3)) * 10.0 ** rng.uniform(-3.0, 1.2, size=(n, 1))
    u_n = np.sum(u * nrm, axis=-1, keepdims=True)
    speed_in = rng.uniform(0.05, 10.0, size=(n, 1))
    u = u - u_n * nrm - speed_in * nrm  # tangential part kept, normal part towards the surface
    w = rng.normal(size=(n, 3)) * 10.0 ** rng.uniform(-1.0, 2.7, size=(n, 1))
    u[:10] = -speed_in[:10] * nrm[:10]
    w[:10] = 0.0
    return u + vs, w, nrm, vs


def impact_scale(v, w, vs):
    """Magnitude of the velocities in the law (m/s) and of the spins (rad/s)."""
    s_v = norm(v) + norm(vs) + R * norm(w)
    return s_v, s_v / (SHELL_INERTIA_FACTOR * R) + norm(w)


def sliding(v, w, nrm, vs, contact):
    """The oracle's sliding / rolling switch (bounce.py's docstring), to count both cases."""
    k, e, mu = SHELL_INERTIA_FACTOR, contact.restitution, contact.friction
    u = v - vs
    u_n = np.sum(u * nrm, axis=-1, keepdims=True)
    slip = u - u_n * nrm - R * np.cross(w, nrm)
    return (k / (1.0 + k) * norm(slip) > mu * (1.0 + e) * np.abs(u_n))[..., 0]


@pytest.mark.parametrize("params", PARAMS)
def test_acceleration_matches_the_oracle(params):
    rng = np.random.default_rng(1)
    _, v, w = flight_inputs(rng, N)
    scale = params.k_drag * norm(v) ** 2 + params.k_magnus * norm(w) * norm(v) + params.gravity
    close(acceleration(v, w, params), ref.acceleration(v, w, params), scale)
    for i in range(N):
        close(acceleration(v[i], w[i], params), ref.acceleration(v[i], w[i], params), scale[i])


@pytest.mark.parametrize("params", PARAMS)
def test_rk4_step_matches_the_oracle(params):
    rng = np.random.default_rng(2)
    p, v, w = flight_inputs(rng, N)
    dts = rng.uniform(1e-5, 2e-2, size=N)
    s_p, s_v = norm(p) + 0.02 * norm(v), norm(v) + 0.02 * params.gravity
    for dt in (1e-3, 6.7e-3, 0.0):
        pn, vn = rk4_step(p, v, w, dt, params)
        pr, vr = ref.rk4_step(p, v, w, dt, params)
        close(pn, pr, s_p)
        close(vn, vr, s_v)
    for i in range(N):
        pn, vn = rk4_step(p[i], v[i], w[i], dts[i], params)
        pr, vr = ref.rk4_step(p[i], v[i], w[i], dts[i], params)
        close(pn, pr, s_p[i])
        close(vn, vr, s_v[i])


def test_integrate_matches_the_oracles_steps():
    rng = np.random.default_rng(3)
    p, v, w = flight_inputs(rng, N)
    params, duration, dt = FlightParams(), 0.1234, 0.01
    pr, vr = p, v
    for h in [dt] * 12 + [duration - 12 * dt]:  # integrate's grid: 12 full steps and the rest
        pr, vr = ref.rk4_step(pr, vr, w, h, params)
    pn, vn = integrate(p, v, w, duration, dt, params)
    close(pn, pr, norm(p) + norm(v))
    close(vn, vr, norm(v) + 2.0)


@pytest.mark.parametrize("contact", CONTACTS)
def test_impact_matches_the_oracle_sliding_and_rolling(contact):
    rng = np.random.default_rng(4)
    v, w, nrm, vs = impact_inputs(rng, N)
    s_v, s_w = impact_scale(v, w, vs)
    slides = sliding(v, w, nrm, vs, contact)
    if contact.friction > 0.0:  # with friction both regimes occur often
        assert 50 <= slides.sum() <= N - 50
    vn, wn = impact(v, w, nrm, vs, contact)
    vr, wr = ref.impact(v, w, nrm, vs, contact)
    close(vn, vr, s_v)
    close(wn, wr, s_w)
    for i in range(N):
        vn, wn = impact(v[i], w[i], nrm[i], vs[i], contact, radius=0.021)
        vr, wr = ref.impact(v[i], w[i], nrm[i], vs[i], contact, radius=0.021)
        close(vn, vr, s_v[i])
        close(wn, wr, 2.0 * s_w[i])  # the other radius: r |w| and 1 / (k r) change a little


@pytest.mark.parametrize("model", [PAPER, REALISTIC])
def test_table_bounce_matches_the_oracle(model):
    rng = np.random.default_rng(5)
    v, w, _, _ = impact_inputs(rng, N)
    v[:, 2] = -np.abs(v[:, 2]) - 1e-3  # towards the table
    zeros = np.zeros_like(v)
    s_v, s_w = impact_scale(v, w, zeros)
    if model is REALISTIC:
        slides = sliding(v, w, np.array([0.0, 0.0, 1.0]), zeros, model.table)
        assert 50 <= slides.sum() <= N - 50
    vn, wn = table_bounce(v, w, model)
    vr, wr = ref.table_bounce(v, w, model)
    close(vn, vr, s_v)
    close(wn, wr, s_w)
    for i in range(N):
        vn, wn = table_bounce(v[i], w[i], model)
        vr, wr = ref.table_bounce(v[i], w[i], model)
        close(vn, vr, s_v[i])
        close(wn, wr, s_w[i])


def test_the_oracles_broadcasting_is_kept():
    rng = np.random.default_rng(6)
    params, contact = FlightParams(), REALISTIC.racket
    n3, v5 = np.array([0.0, 0.0, 1.0]), rng.normal(size=(5, 3)) - [0.0, 0.0, 4.0]
    spin = rng.normal(scale=50.0, size=(2, 5, 3))
    # Mixed shapes, a strided view, plain lists and ints.
    shapes_a = [(v5, spin[0, 0]), (v5[0], spin), (v5[::2], spin[1, ::2]), ([1, 0, -3], [0, 10, 0])]
    for v, w in shapes_a:
        a, a_ref = acceleration(v, w, params), ref.acceleration(v, w, params)
        close(a, a_ref, 1e3)
        vn, wn = table_bounce(v, w, REALISTIC)
        vr, wr = ref.table_bounce(v, w, REALISTIC)
        close(vn, vr, 1e3)
        close(wn, wr, 1e6)
        vn, wn = impact(v, w, n3, np.zeros(3), contact)
        vr, wr = ref.impact(v, w, n3, np.zeros(3), contact)
        close(vn, vr, 1e3)
        close(wn, wr, 1e6)
    for p, v, w in [(np.zeros(3), v5, spin), (spin, v5, np.zeros(3)), (v5, v5[1], spin[0, 1])]:
        pn, vn = rk4_step(p, v, w, 2e-3, params)
        pr, vr = ref.rk4_step(p, v, w, 2e-3, params)
        close(pn, pr, 1e3)
        # The oracle's v_next ignores p's shape; here both results take the full broadcast shape.
        assert vn.shape == np.broadcast_shapes(np.shape(p), np.shape(v), np.shape(w))
        close(vn, np.broadcast_to(vr, vn.shape), 1e3)
    empty = np.zeros((0, 3))
    assert acceleration(empty, n3, params).shape == (0, 3)
    assert rk4_step(empty, empty, n3, 1e-3, params)[0].shape == (0, 3)
    assert table_bounce(empty, n3, PAPER)[1].shape == (0, 3)


def test_receding_balls_are_rejected():
    v = np.array([[1.0, 0.0, -2.0], [1.0, 0.0, 2.0]])  # the second moves away from the table
    with pytest.raises(ValueError, match="does not approach"):
        table_bounce(v, np.zeros(3), REALISTIC)
    with pytest.raises(ValueError, match="does not approach"):
        ref.table_bounce(v, np.zeros(3), REALISTIC)
    moving_away = np.array([0.0, 0.0, -3.0])  # the surface recedes faster than the ball
    with pytest.raises(ValueError, match="does not approach"):
        impact(v[0], np.zeros(3), [0.0, 0.0, 1.0], moving_away, REALISTIC.racket)
