"""``simulate.sample_flight``: one ball's reference flight at given times, contacts chosen, and the
table's real geometry (surface height, net up or not): analytic drag-free flights and the
scene engine's own sampled flights (``simulate.trajectories``) as references."""

from __future__ import annotations

import numpy as np
import pytest

from ttdrake.physics.bounce import PAPER, REALISTIC, BounceModel, ContactParams
from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.flight import FlightParams
from ttdrake.physics.simulate import advance, sample_flight, trajectories
from ttdrake.physics.table import BALL_RADIUS, NET_HEIGHT, NET_X, TableGeometry

G = 9.81  # m/s^2
DRAG_FREE = FlightParams(k_drag=0.0, k_magnus=0.0, gravity=G)
# An incoming ball: from behind the opponent's end, over the net, onto the robot's half.
INCOMING = np.array([2.9, 0.2, 0.30, -5.0, -0.3, 1.7, 5.0, -40.0, 20.0])


def _parabola(p0: np.ndarray, v0: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = p0 + np.outer(t, v0)
    p[:, 2] -= 0.5 * G * t**2
    v = np.tile(v0, (len(t), 1))
    v[:, 2] -= G * t
    return p, v


def test_drag_free_flight_without_contacts_is_a_parabola():
    cfg = PhysicsConfig(flight=DRAG_FREE)
    t = np.linspace(0.0, 0.8, 41)
    f = sample_flight(INCOMING, t, cfg, contacts=())
    p, v = _parabola(INCOMING[:3], INCOMING[3:6], t)
    np.testing.assert_allclose(f.p, p, rtol=0, atol=1e-12)
    np.testing.assert_allclose(f.v, v, rtol=0, atol=1e-12)
    np.testing.assert_allclose(f.w, np.tile(INCOMING[6:], (len(t), 1)))
    assert f.contact_t.size == 0 and f.p[-1, 2] < 0.0  # through the table: no contact asked


@pytest.mark.parametrize("surface_z", [-0.03, 0.0, 0.02, 0.05])
def test_table_offset_moves_the_bounce_as_the_parabola_says(surface_z):
    table = TableGeometry(surface_z=surface_z)
    cfg = PhysicsConfig(flight=DRAG_FREE, bounce=PAPER, table=table)
    p0, v0 = INCOMING[:3], INCOMING[3:6]
    # z0 + vz t - g t^2 / 2 = surface_z + r
    drop = p0[2] - BALL_RADIUS - surface_z
    t_b = (v0[2] + np.sqrt(v0[2] ** 2 + 2.0 * G * drop)) / G
    t = np.linspace(0.0, t_b + 0.15, 30)
    f = sample_flight(INCOMING, t, cfg, contacts=("table",))
    assert f.contact_kind == ("table",)
    assert f.contact_t[0] == pytest.approx(t_b, abs=1e-12)
    (p_c,), (v_c,) = _parabola(p0, v0, np.array([t_b]))
    np.testing.assert_allclose(f.contact_p[0], p_c, atol=1e-10)
    assert f.contact_p[0, 2] == pytest.approx(surface_z + BALL_RADIUS, abs=1e-12)
    # the paper's bounce (e = 1, no friction) mirrors v_z: another parabola from the contact
    v_out = v_c * [1.0, 1.0, -1.0]
    after = t > t_b
    p_ref, v_ref = _parabola(p_c, v_out, t[after] - t_b)
    np.testing.assert_allclose(f.p[after], p_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(f.v[after], v_ref, rtol=0, atol=1e-9)
    before = ~after
    p_ref, _ = _parabola(p0, v0, t[before])
    np.testing.assert_allclose(f.p[before], p_ref, rtol=0, atol=1e-12)


def test_raised_table_bounces_earlier_by_height_over_speed():
    cfg0 = PhysicsConfig(bounce=REALISTIC)
    t = np.array([0.0, 1.0])
    t0 = sample_flight(INCOMING, t, cfg0).contacts_of("table")[0]
    dz = 0.01
    cfg1 = PhysicsConfig(bounce=REALISTIC, table=TableGeometry(surface_z=dz))
    f1 = sample_flight(INCOMING, t, cfg1)
    t1 = f1.contacts_of("table")[0]
    v_z = sample_flight(INCOMING, [t0], cfg0, contacts=()).v[0, 2]
    # first order: the surface dz higher is met dz / |v_z| earlier (drag, Magnus included)
    assert t0 - t1 == pytest.approx(dz / abs(v_z), rel=0.02)
    assert f1.contact_p[0, 2] == pytest.approx(dz + BALL_RADIUS, abs=1e-12)


def test_matches_the_scene_engine_sampled_flight():
    cfg = PhysicsConfig(bounce=REALISTIC)
    period = 1.0 / 150.0
    t_ref, s_ref = trajectories(INCOMING, 1.2, period, cfg)
    f = sample_flight(INCOMING, t_ref, cfg, contacts=("table", "net", "floor"))
    np.testing.assert_allclose(f.state, s_ref[:, 0], rtol=0, atol=1e-9)
    assert f.contact_kind == ("table", "floor") and 0.0 < f.contact_p[0, 0] < NET_X
    # the same at a few irregular times (each sample is one engine call from the last)
    t_odd = np.sort(np.random.default_rng(4).uniform(0.0, 1.2, 7))
    g = sample_flight(INCOMING, t_odd, cfg, contacts=("table", "net", "floor"))
    for k, tk in enumerate(t_odd):
        s, _, _ = advance(INCOMING, tk, cfg)
        np.testing.assert_allclose(g.state[k], s, rtol=0, atol=1e-9)


def _low_over_net(clearance: float) -> np.ndarray:
    """A ball crossing the net plane level, its centre ``clearance`` above net top + r."""
    z = NET_HEIGHT + BALL_RADIUS + clearance
    # level flight near the net: start at the top of a shallow arc 0.2 m before the net
    return np.array([NET_X + 0.2, 0.0, z, -6.0, 0.0, 0.0, 0.0, 0.0, 0.0])


def test_net_is_part_of_the_geometry_and_follows_the_surface():
    ball = _low_over_net(0.01)  # clears the nominal net by 1 cm
    t = np.array([0.0, 0.4])
    assert "net" not in sample_flight(ball, t).contact_kind
    raised = PhysicsConfig(table=TableGeometry(surface_z=0.03))  # net top 3 cm higher too
    f = sample_flight(ball, t, raised)
    assert f.contact_kind[0] == "net"
    assert f.contact_p[0, 0] == pytest.approx(NET_X + BALL_RADIUS, abs=1e-12)
    assert f.v[-1, 0] > -1.0  # the soft net stopped it
    low = _low_over_net(-0.05)  # into the net
    assert sample_flight(low, t).contact_kind[0] == "net"
    no_net = PhysicsConfig(table=TableGeometry(net_mounted=False))
    for g in (sample_flight(low, t, no_net), sample_flight(low, t, contacts=("table",))):
        assert "net" not in g.contact_kind and g.p[-1, 0] < NET_X - 1.0


def test_ball_comes_to_rest_on_an_offset_surface():
    dead = BounceModel(
        "dead",
        table=ContactParams(restitution=0.3, friction=0.3),
        racket=REALISTIC.racket,
        net=REALISTIC.net,
    )
    cfg = PhysicsConfig(bounce=dead, table=TableGeometry(surface_z=-0.02))
    ball = np.array([1.0, 0.0, 0.3, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    f = sample_flight(ball, np.linspace(0.0, 1.5, 16), cfg)
    assert np.isfinite(f.rest_t) and set(f.contact_kind) == {"table"}
    rest = f.t > f.rest_t
    assert rest.any()
    np.testing.assert_allclose(f.p[rest, 2], -0.02 + BALL_RADIUS, atol=1e-12)
    assert np.all(f.v[rest] == 0.0)


def test_floor_contact_and_bad_arguments():
    beside = np.array([1.0, 1.2, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # off the table's side
    f = sample_flight(beside, [0.0, 0.6], contacts=("table", "floor"))
    assert f.contact_kind == ("floor",)
    assert f.contact_p[0, 2] == pytest.approx(TableGeometry().floor_z + BALL_RADIUS, abs=1e-12)
    with pytest.raises(ValueError, match="unknown contacts"):
        sample_flight(INCOMING, [0.0], contacts=("racket",))
    with pytest.raises(ValueError, match="non-decreasing"):
        sample_flight(INCOMING, [0.2, 0.1])
    with pytest.raises(ValueError, match="scene engine"):
        PhysicsConfig(table=TableGeometry(surface_z=0.01)).param_vector()
    with pytest.raises(ValueError, match="scene engine"):
        advance(INCOMING, 0.1, PhysicsConfig(table=TableGeometry(net_mounted=False)))
