"""Camera model, triangulation, the tests' float flight model (``reference_flight``), spin fit,
tracker and hit prediction (no rendering: detections are projections of ground-truth flights plus
seeded pixel noise)."""

from __future__ import annotations

import numpy as np
import pytest
import reference_flight as rf

from ttdrake.estimation.camera_model import default_stereo_rig, load_calibration, save_calibration
from ttdrake.estimation.detection import Detection
from ttdrake.estimation.hit_prediction import predict_hit
from ttdrake.estimation.spin_fit import SpinFitConfig, fit_spin
from ttdrake.estimation.tracker import BallTracker
from ttdrake.estimation.triangulation import TriangulationConfig, triangulate
from ttdrake.physics.bounce import REALISTIC, table_bounce
from ttdrake.physics.flight import FlightParams, rk4_step
from ttdrake.scenarios.incoming import sample_incoming

RIG = default_stereo_rig(640, 512)


@pytest.mark.parametrize("suffix", [".json", ".yaml"])
def test_calibration_file_round_trip(tmp_path, suffix):
    path = tmp_path / f"rig{suffix}"
    save_calibration(path, RIG)
    back = load_calibration(path)
    for a, b in zip(RIG.cameras, back.cameras, strict=True):
        assert a.name == b.name and (a.width, a.height) == (b.width, b.height)
        np.testing.assert_allclose(a.K, b.K)
        np.testing.assert_allclose(a.dist, b.dist)
        np.testing.assert_allclose(a.R_TC, b.R_TC)
        np.testing.assert_allclose(a.p_TC, b.p_TC)


def test_calibration_file_rejects_unknown_key(tmp_path):
    path = tmp_path / "bad.json"
    save_calibration(path, RIG)
    path.write_text(path.read_text().replace('"fx"', '"fxx"', 1))
    with pytest.raises(ValueError, match=r"bad.json: cameras\.camera_left\.fxx: unknown field"):
        load_calibration(path)


def test_projection_and_undistortion_invert():
    p_T = np.array([[0.0, 0.7, 0.0], [2.7, -0.7, 0.3], [1.0, 0.0, 0.5], [-0.2, 0.3, 0.2]])
    for cam in RIG.cameras:
        uv = cam.project(p_T)
        assert np.all(cam.in_image(uv))
        rays = cam.rays_T(uv)
        d = p_T - cam.p_TC
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        np.testing.assert_allclose(rays, d, atol=1e-9)


def test_triangulation_exact_and_gate_rejects_mismatch():
    p = np.array([1.2, 0.1, 0.3])
    q = np.array([0.5, -0.4, 0.02])  # a second ball
    dl = [Detection(*RIG.left.project(x), 40.0, 3.5) for x in (p, q)]
    dr = [Detection(*RIG.right.project(x), 40.0, 3.5) for x in (q, p)]
    pts = triangulate(RIG, dl, dr, TriangulationConfig())
    assert len(pts) == 2  # the two true pairs; the cross pairs fail the epipolar gate
    found = sorted([pt.p_TB for pt in pts], key=lambda x: x[0])
    np.testing.assert_allclose(found[0], q, atol=1e-7)
    np.testing.assert_allclose(found[1], p, atol=1e-7)
    assert all(pt.reprojection_px < 1e-5 for pt in pts)


def test_reference_flight_rk4_matches_flight_rk4_step():
    prm = FlightParams()
    p, v, w = np.array([1.0, 0.2, 0.3]), np.array([-5.0, 0.4, 1.2]), np.array([5.0, -40.0, 12.0])
    p_ref, v_ref = rk4_step(p, v, w, 0.0067, prm)
    p_f, v_f = rf.rk4(tuple(p), tuple(v), tuple(w), 0.0067, prm)
    np.testing.assert_allclose(p_f, p_ref, rtol=0, atol=1e-14)
    np.testing.assert_allclose(v_f, v_ref, rtol=0, atol=1e-14)


def test_step_with_bounce_matches_located_contact():
    prm = FlightParams()
    p, v, w = (1.0, 0.0, 0.03), (-4.0, 0.0, -2.0), (0.0, 30.0, 0.0)
    p1, v1, w1, tau = rf.step_with_bounce(p, v, w, 0.01, prm, REALISTIC)
    assert tau is not None and 0.0 < tau < 0.01
    pc, vc = rk4_step(np.array(p), np.array(v), np.array(w), tau, prm)
    assert pc[2] == pytest.approx(0.02, abs=1e-9)
    vb, wb = table_bounce(vc, np.array(w), REALISTIC)
    np.testing.assert_allclose(w1, wb)
    p_ref, v_ref = rk4_step(pc, vb, wb, 0.01 - tau, prm)
    np.testing.assert_allclose(p1, p_ref, atol=1e-12)
    assert v1[2] > 0.0


def test_transition_matches_finite_differences():
    prm = FlightParams()
    v, w, dt = np.array([-5.0, 0.5, 1.0]), np.array([3.0, -50.0, 10.0]), 1.0 / 150
    x0 = np.array([1.0, 0.0, 0.3, *v])
    _, v1 = rk4_step(x0[:3], v, w, dt, prm)
    F = rf.transition(0.5 * (v + v1), w, dt, prm)  # linearised at mid-step, as the EKF does
    num = np.zeros((6, 6))
    for i in range(6):
        dx = np.zeros(6)
        dx[i] = 1e-6
        a = np.concatenate(rk4_step(x0[:3] + dx[:3], x0[3:] + dx[3:], w, dt, prm))
        b = np.concatenate(rk4_step(x0[:3] - dx[:3], x0[3:] - dx[3:], w, dt, prm))
        num[:, i] = (a - b) / 2e-6
    np.testing.assert_allclose(F, num, atol=3e-6)  # second order in dt: |F - I| ~ 7e-3


def test_spin_fit_recovers_perpendicular_spin():
    rng = np.random.default_rng(11)
    errs = []
    for _ in range(6):
        traj = sample_incoming(rng)
        t = np.arange(0.0, traj.t_bounce - 0.005, 1.0 / 150)
        y = np.array([traj.state(s)[0] for s in t]) + rng.normal(0.0, 0.0015, (len(t), 3))
        fit = fit_spin(t, y, traj.params, SpinFitConfig())
        e = fit.w - traj.w[0]
        u = traj.v[0] / np.linalg.norm(traj.v[0])
        errs.append(np.linalg.norm(e - (e @ u) * u))
    assert np.median(errs) < 8.0  # rad/s, spins up to 60 rad/s, 1.5 mm position noise


def _run_tracker(traj, rng, sigma_px=0.4, drop=0.05, blackout=None, distractor=None):
    tracker = BallTracker(params=traj.params)
    last, estimates = None, []
    for t in np.arange(rng.uniform(0, 1 / 150), traj.t_hit, 1.0 / 150):
        p, _, _ = traj.state(t)
        dets = []
        for cam in RIG.cameras:
            d = []
            if rng.random() > drop and not (blackout and blackout[0] <= t < blackout[1]):
                uv = cam.project(p) + rng.normal(0.0, sigma_px, 2)
                d.append(Detection(uv[0], uv[1], 40.0, 3.5))
            if distractor is not None:
                uv = cam.project(distractor) + rng.normal(0.0, sigma_px, 2)
                d.append(Detection(uv[0], uv[1], 40.0, 3.5))
            dets.append(d)
        tracker.step(t, triangulate(RIG, dets[0], dets[1], TriangulationConfig()))
        est = tracker.estimate()
        estimates.append((t, est))
        assert np.all(np.isfinite(est.p_TB)) and np.all(np.isfinite(est.P))
        if est.valid and t <= traj.t_hit - 0.1:
            hp = predict_hit(est.t, np.r_[est.p_TB, est.v_TB], est.P, est.w_B, traj.params)
            assert np.all(np.isfinite(hp.as_vector()))
            if hp.valid:
                last = hp
    return last, estimates


def test_tracker_and_hit_prediction_accuracy_with_distractor():
    rng = np.random.default_rng(5)
    pos, vel = [], []
    for _ in range(4):
        traj = sample_incoming(rng)
        last, _ = _run_tracker(traj, rng, distractor=np.array([0.7, 0.3, 0.02]))
        p_h, v_h, _ = traj.hit_state()
        assert last is not None and abs(last.t_hit - traj.t_hit) < 0.005
        pos.append(np.linalg.norm(last.p_TB - p_h))
        vel.append(np.linalg.norm(last.v_TB - v_h))
    assert np.median(pos) < 0.010  # m
    assert np.median(vel) < 0.05  # m/s


def test_tracker_says_no_estimate_when_ball_leaves_view_and_recovers():
    rng = np.random.default_rng(9)
    traj = sample_incoming(rng)
    gap = (0.15, 0.35)  # s, no detections at all (ball hidden / out of view)
    _, estimates = _run_tracker(traj, rng, drop=0.0, blackout=gap)
    during = [e.valid for t, e in estimates if gap[0] + 0.11 < t < gap[1]]
    after = [e.valid for t, e in estimates if t > gap[1] + 0.06]
    before = [e.valid for t, e in estimates if 0.05 < t < gap[0]]
    assert all(before) and not any(during) and all(after)
    assert all(np.all(e.p_TB == 0.0) for t, e in estimates if not e.valid)
