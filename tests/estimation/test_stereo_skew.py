"""Stereo pairs whose exposures are up to a frame apart (software-paired, free-running cameras):
``stereo_sync`` moves the earlier camera's detections to the later time before triangulation,
and the tracker (``BallTracker.step_stereo``) gives the hit state it gives for simultaneous
exposures. Pairing the same frames as if they were simultaneous loses the track or biases it.
Detections are projections of ground-truth flights plus seeded pixel noise."""

from __future__ import annotations

import numpy as np
import pytest

from ttdrake.estimation.camera_model import default_stereo_rig
from ttdrake.estimation.detection import Detection
from ttdrake.estimation.hit_prediction import HitPrediction, predict_hit
from ttdrake.estimation.stereo_sync import CameraFrame, StereoSyncConfig, synchronise
from ttdrake.estimation.tracker import BallTracker
from ttdrake.estimation.triangulation import TriangulationConfig, triangulate
from ttdrake.scenarios.incoming import sample_incoming

FPS = 150.0
PERIOD = 1.0 / FPS
RIG = default_stereo_rig(640, 512, rate_hz=FPS)
PIXEL_SIGMA = 0.2  # px per axis
# the gate at five times the pixel noise: a correct simultaneous pair always passes
TRI = TriangulationConfig(pixel_sigma=PIXEL_SIGMA, max_reprojection_px=5.0 * PIXEL_SIGMA)
SEEDS = (0, 1, 2, 3)


def _flight(seed: int):
    rng = np.random.default_rng(seed)
    traj = sample_incoming(rng)
    noise = rng.normal(0.0, PIXEL_SIGMA, (2, 400, 2))  # the same noise at every skew
    return traj, noise


def _det(cam, p: np.ndarray, noise: np.ndarray) -> Detection:
    u, v = cam.project(p) + noise
    return Detection(u, v, 40.0, 3.5)


def _run(
    traj, noise, lag_frames: float, naive: bool = False, tri: TriangulationConfig = TRI
) -> tuple[HitPrediction | None, int]:
    """Camera B (right) exposes ``lag_frames`` periods after camera A (left) (< 0: before). The
    last hit prediction made 0.1 s or more before the hit, and the number of valid estimates.
    ``naive``: triangulate the pair as one exposure at the mean time."""
    tracker = BallTracker(params=traj.params, rate_hz=FPS)
    last, n_valid = None, 0
    for k, t_a in enumerate(np.arange(0.003, traj.t_hit, PERIOD)):
        t_b = t_a - lag_frames * PERIOD
        left = [_det(RIG.left, traj.state(t_a)[0], noise[0, k])]
        right = [_det(RIG.right, traj.state(t_b)[0], noise[1, k])]
        if naive:
            tracker.step(0.5 * (t_a + t_b), triangulate(RIG, left, right, tri))
        else:
            tracker.step_stereo(RIG, t_a, left, t_b, right, tri)
        est = tracker.estimate()
        n_valid += est.valid
        if est.valid and est.t <= traj.t_hit - 0.1:
            hp = predict_hit(est.t, np.r_[est.p_TB, est.v_TB], est.P, est.w_B, traj.params)
            last = hp if hp.valid else last
    return last, n_valid


@pytest.fixture(scope="module")
def zero_skew():
    out = {}
    for seed in SEEDS:
        traj, noise = _flight(seed)
        out[seed] = (traj, noise, *_run(traj, noise, 0.0))
    return out


@pytest.mark.parametrize("lag_frames", [0.0, 0.5, 1.0, -0.5])
def test_skewed_pairs_give_the_zero_skew_hit_state(zero_skew, lag_frames):
    for traj, noise, ref, n_ref in zero_skew.values():
        hp, n_valid = _run(traj, noise, lag_frames)
        assert hp is not None and ref is not None
        assert np.linalg.norm(hp.p_TB - ref.p_TB) < 0.002  # m
        assert np.linalg.norm(hp.v_TB - ref.v_TB) < 0.015  # m/s
        assert abs(hp.t_hit - ref.t_hit) < 0.0005  # s
        assert n_valid >= n_ref - 3  # at most a frame or two later to start
        p_h, _, _ = traj.hit_state()
        assert np.linalg.norm(hp.p_TB - p_h) < 0.008


def test_naive_pairing_loses_the_track_a_frame_apart(zero_skew):
    # Most pairs a frame apart fail the reprojection gate: no point, no track.
    for traj, noise, _, n_ref in zero_skew.values():
        _, n_valid = _run(traj, noise, 1.0, naive=True)
        assert n_valid < 0.5 * n_ref


@pytest.mark.parametrize("lag_frames", [0.5, 1.0])
def test_naive_pairing_biases_the_hit_state(zero_skew, lag_frames):
    # With the gate opened so that skewed pairs do make points, they are off.
    loose = TriangulationConfig(pixel_sigma=PIXEL_SIGMA, max_reprojection_px=20.0)
    errs = {True: [], False: []}
    for traj, noise, _, _ in zero_skew.values():
        ref, _ = _run(traj, noise, 0.0, tri=loose)
        for naive in (True, False):
            hp, _ = _run(traj, noise, lag_frames, naive=naive, tri=loose)
            errs[naive].append(
                (np.linalg.norm(hp.p_TB - ref.p_TB), np.linalg.norm(hp.v_TB - ref.v_TB))
            )
    naive, synced = np.mean(errs[True], axis=0), np.mean(errs[False], axis=0)
    assert naive[0] > 2e-3 and naive[0] > 3.0 * synced[0]  # m
    assert naive[1] > 3.0 * synced[1]  # m/s


def _pair(t_a: float, t_b: float, traj):
    left = [Detection(*RIG.left.project(traj.state(t_a)[0]), 40.0, 3.5)]
    right = [Detection(*RIG.right.project(traj.state(t_b)[0]), 40.0, 3.5)]
    return left, right


def test_predicted_motion_moves_the_earlier_camera_exactly():
    traj, _ = _flight(5)
    t_a = 0.2
    t_b = t_a - 0.7 * PERIOD

    def truth(t):
        return traj.state(t)[0]

    left, right = _pair(t_a, t_b, traj)
    t, dl, dr = synchronise(RIG, t_a, left, t_b, right, truth)
    assert t == t_a and dl == left
    np.testing.assert_allclose(dr[0].uv, RIG.right.project(truth(t_a)), atol=1e-9)
    (pt,) = triangulate(RIG, dl, dr, TRI)
    np.testing.assert_allclose(pt.p_TB, truth(t_a), atol=1e-7)
    # the right camera later than the left: the left one moves
    t, dl, dr = synchronise(RIG, t_b, left, t_a, right, truth)  # (times swapped on purpose)
    assert t == t_a and dr == right


def test_image_velocity_moves_detections_before_a_track():
    traj, _ = _flight(5)
    t_a, t_b = 0.2, 0.2 - PERIOD
    still = np.array([200.0, 300.0])  # a resting orange object in the right image
    prev_uv = np.array([RIG.right.project(traj.state(t_b - PERIOD)[0]), still])
    previous = (None, CameraFrame(t_b - PERIOD, prev_uv))
    left, right = _pair(t_a, t_b, traj)
    right = [*right, Detection(*still, 40.0, 3.5), Detection(10.0, 10.0, 40.0, 3.5)]
    t, _, dr = synchronise(RIG, t_a, left, t_b, right, None, previous)
    assert t == t_a and len(dr) == 2  # no partner in reach for (10, 10): left out
    # one frame of extrapolation with the last frame's image velocity: within a tenth of a px
    assert np.linalg.norm(dr[0].uv - RIG.right.project(traj.state(t_a)[0])) < 0.1
    np.testing.assert_allclose(dr[1].uv, still)  # at rest: stays
    # a predictor without a track, or no previous frame: nothing can be brought to t_a
    _, dl, dr = synchronise(RIG, t_a, left, t_b, right, lambda t: None)
    assert dl == left and dr == []


def test_simultaneous_pair_is_left_as_it_is():
    traj, _ = _flight(5)
    left, right = _pair(0.2, 0.2, traj)
    t, dl, dr = synchronise(RIG, 0.2, left, 0.2 + 1e-7, right, None)
    assert t == pytest.approx(0.2, abs=1e-6) and dl is left and dr is right
    assert StereoSyncConfig().simultaneous_s > 1e-7
