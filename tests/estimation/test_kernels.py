"""The compiled per-frame kernels against their numpy references (``references``), and the
compiled hit prediction against the physics engine's exact plane crossing
(``simulate.fly_to_plane``)."""

from __future__ import annotations

import numpy as np
import pytest
from references import (
    ekf_predict_reference,
    ekf_update_reference,
    fit_spin_reference,
    predict_hit_reference,
    triangulate_reference,
)

from ttdrake.estimation import kernels as kn
from ttdrake.estimation.camera_model import default_stereo_rig
from ttdrake.estimation.detection import Detection
from ttdrake.estimation.ekf import BallEKF
from ttdrake.estimation.hit_prediction import predict_hit
from ttdrake.estimation.spin_fit import SpinFitConfig, fit_spin
from ttdrake.estimation.triangulation import (
    TriangulationConfig,
    camera_rows,
    triangulate,
    triangulate_pair,
)
from ttdrake.physics.bounce import REALISTIC
from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.flight import FlightParams
from ttdrake.physics.simulate import fly_to_plane
from ttdrake.physics.table import HIT_PLANE_X
from ttdrake.scenarios.incoming import sample_incoming

RIG = default_stereo_rig(640, 512)


def _ekf_pair(p, v, w, seed=0):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(6, 6)) * 0.01
    a, b = BallEKF(), BallEKF()
    for e in (a, b):
        e.initialize(0.0, np.array(p), np.array(v), np.eye(3) * 1e-6)
        e.P = A @ A.T + np.eye(6) * 1e-6
        e.w = np.array(w, dtype=float)
    return a, b


@pytest.mark.parametrize(
    "p, v, w",
    [
        ((1.0, 0.2, 0.3), (-5.0, 0.4, 1.2), (5.0, -40.0, 12.0)),  # free flight
        ((1.0, 0.0, 0.03), (-4.0, 0.3, -2.0), (0.0, 30.0, 0.0)),  # table contact in the step
    ],
)
def test_ekf_kernels_match_reference(p, v, w):
    a, b = _ekf_pair(p, v, w)
    ba = a.predict(0.01)
    bb = ekf_predict_reference(b, 0.01)
    assert ba == bb
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-13)
    np.testing.assert_allclose(a.w, b.w, rtol=0, atol=1e-11)
    np.testing.assert_allclose(a.P, b.P, rtol=1e-10, atol=1e-15)
    if ba:
        assert a.last_bounce_t == pytest.approx(b.last_bounce_t, abs=1e-15)
    z, cov = np.array(p) + [0.002, -0.001, 0.001], np.eye(3) * 4e-6
    y, S = b.innovation(z, cov)
    assert a.mahalanobis2(z, cov) == pytest.approx(float(y @ np.linalg.solve(S, y)), rel=1e-10)
    assert a.update(z, cov) and ekf_update_reference(b, z, cov)
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-13)
    np.testing.assert_allclose(a.P, b.P, rtol=1e-9, atol=1e-16)


def test_spin_fit_kernel_matches_reference():
    rng = np.random.default_rng(3)
    cfg = SpinFitConfig()
    for _ in range(3):
        traj = sample_incoming(rng)
        t = np.arange(0.0, traj.t_bounce - 0.005, 1.0 / 150)
        y = np.array([traj.state(s)[0] for s in t]) + rng.normal(0.0, 0.0015, (len(t), 3))
        prior = rng.normal(0.0, 20.0, 3)
        a = fit_spin(t, y, traj.params, cfg, w_prior=prior, prior_sigma=30.0)
        b = fit_spin_reference(t, y, traj.params, cfg, w_prior=prior, prior_sigma=30.0)
        np.testing.assert_allclose(a.w, b.w, rtol=0, atol=1e-7)
        np.testing.assert_allclose(a.v0, b.v0, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.p0, b.p0, rtol=0, atol=1e-10)
        np.testing.assert_allclose(a.cov_w, b.cov_w, rtol=1e-7)
        assert a.rms_m == pytest.approx(b.rms_m, rel=1e-7)
    assert fit_spin(t[:5], y[:5], traj.params, cfg) is None


def test_triangulation_kernel_matches_reference():
    rows = camera_rows(RIG)
    for p in ([1.2, 0.1, 0.3], [-0.1, -0.5, 0.05], [2.5, 0.6, 0.8]):
        il = RIG.left.project(np.array(p), distort=False) + [0.3, -0.2]
        ir = RIG.right.project(np.array(p), distort=False) + [-0.1, 0.4]
        q_ref, err_ref, J_ref = triangulate_pair(RIG, il, ir, 2)
        q, J = np.empty(3), np.empty((4, 3))
        err = kn.triangulate_ideal(il[0], il[1], ir[0], ir[1], rows, 2, q, J)
        np.testing.assert_allclose(q, q_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(J, J_ref, rtol=1e-12)
        assert err == pytest.approx(err_ref, rel=1e-9)


def test_projection_kernel_matches_camera_model():
    rows = camera_rows(RIG)
    for p in ([1.2, 0.1, 0.3], [-0.1, -0.5, 0.05], [2.9, 0.7, 0.8]):
        for cam, row in zip(RIG.cameras, rows, strict=True):
            u, v, z = kn.project_distorted(row, *p)
            np.testing.assert_allclose([u, v], cam.project(np.array(p)), rtol=0, atol=1e-9)
            assert z == pytest.approx(cam.to_camera(np.array(p))[2], abs=1e-12)


def _states(n=6, seed=4):
    """Estimates along ground-truth flights: before the bounce (the plane is reached through a
    table contact) and after it."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        traj = sample_incoming(rng)
        for t in (0.3 * traj.t_bounce, traj.t_bounce + 0.4 * (traj.t_hit - traj.t_bounce)):
            p, v, w = traj.state(t)
            out.append((t, np.r_[p, v], w, traj.params))
    return out


def test_hit_kernel_matches_reference():
    A = np.random.default_rng(1).normal(size=(6, 6)) * 0.003
    P = A @ A.T
    for t, x, w, prm in _states():
        a = predict_hit(t, x, P, w, prm)
        b = predict_hit_reference(t, x, P, w, prm)
        assert a.valid and b.valid
        assert a.t_hit == pytest.approx(b.t_hit, abs=1e-12)
        np.testing.assert_allclose(a.p_TB, b.p_TB, rtol=0, atol=1e-11)
        np.testing.assert_allclose(a.v_TB, b.v_TB, rtol=0, atol=1e-10)
        np.testing.assert_allclose(a.w_B, b.w_B, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.cov, b.cov, rtol=1e-7, atol=1e-14)
    assert not predict_hit(0.0, np.r_[1.0, 0, 0.3, 2.0, 0, 0], P, np.zeros(3), FlightParams()).valid


def test_hit_prediction_reproduces_engine_plane_crossing():
    """The physics engine locates the plane crossing and the table contact by regula falsi on
    1 ms RK4 steps; the prediction (5 ms steps, bisection) must land on the same state."""
    for t, x, w, prm in _states():
        hp = predict_hit(t, x, np.eye(6) * 1e-6, w, prm)
        cfg = PhysicsConfig(flight=prm, bounce=REALISTIC)
        arr = fly_to_plane(np.r_[x, w][None], HIT_PLANE_X, cfg)
        assert arr.arrived[0]
        assert hp.t_hit - t == pytest.approx(arr.time[0], abs=1e-7)
        np.testing.assert_allclose(hp.p_TB, arr.state[0, :3], rtol=0, atol=2e-7)  # m
        np.testing.assert_allclose(hp.v_TB, arr.state[0, 3:6], rtol=0, atol=2e-6)  # m/s
        np.testing.assert_allclose(hp.w_B, arr.state[0, 6:9], rtol=0, atol=1e-6)  # rad/s


def test_undistortion_kernel_matches_opencv():
    rows = camera_rows(RIG)
    rng = np.random.default_rng(2)
    for cam, row in zip(RIG.cameras, rows, strict=True):
        uv = rng.uniform([0.0, 0.0], [cam.width - 1.0, cam.height - 1.0], (200, 2))
        xy = cam.undistort_pixels(uv)
        ref = np.stack([cam.fx * xy[:, 0] + cam.cx, cam.fy * xy[:, 1] + cam.cy], 1)
        got = np.array([kn.undistort_ideal(row, u, v) for u, v in uv])
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-7)  # px


def test_triangulate_matches_reference_with_outliers():
    rng = np.random.default_rng(8)
    cfg = TriangulationConfig()
    for _ in range(20):
        pts = rng.uniform([-0.3, -0.7, 0.0], [2.8, 0.7, 0.8], (3, 3))
        dl = [Detection(*(RIG.left.project(x) + rng.normal(0, 0.5, 2)), 30.0, 3.0) for x in pts]
        dr = [Detection(*(RIG.right.project(x) + rng.normal(0, 0.5, 2)), 30.0, 3.0) for x in pts]
        dr = dr[1:] + [Detection(*rng.uniform(0, 500, 2), 30.0, 3.0)]  # one lost, one stray
        a = triangulate(RIG, dl, dr, cfg)
        b = triangulate_reference(RIG, dl, dr, cfg)
        assert len(a) == len(b)
        for pa, pb in zip(a, b, strict=True):
            np.testing.assert_allclose(pa.p_TB, pb.p_TB, rtol=0, atol=1e-9)
            np.testing.assert_allclose(pa.cov, pb.cov, rtol=1e-6)
            np.testing.assert_allclose(pa.uv_left, pb.uv_left)
            np.testing.assert_allclose(pa.uv_right, pb.uv_right)
            assert pa.reprojection_px == pytest.approx(pb.reprojection_px, abs=1e-7)
