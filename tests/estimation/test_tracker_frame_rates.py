"""The tracker at camera rates from 25 to 200 fps: its time constants follow the rate it is built
for (``TrackerConfig.timing``), so a track starts, holds through missed frames and gives a valid
state at each rate. Detections are projections of ground-truth flights plus seeded pixel noise."""

from __future__ import annotations

import numpy as np
import pytest

from ttdrake.estimation.camera_model import default_stereo_rig
from ttdrake.estimation.detection import Detection
from ttdrake.estimation.hit_prediction import predict_hit
from ttdrake.estimation.tracker import BallTracker, TrackerConfig
from ttdrake.estimation.triangulation import TriangulationConfig, triangulate
from ttdrake.scenarios.incoming import sample_incoming

PIXEL_SIGMA = 0.2  # px, light detection noise per axis


def _observe(rig, traj, rng, t, hidden=False):
    """Triangulated candidates of the ball at time t (none when hidden)."""
    if hidden:
        return []
    p, _, _ = traj.state(t)
    dets = [
        [Detection(*(cam.project(p) + rng.normal(0.0, PIXEL_SIGMA, 2)), 40.0, 3.5)]
        for cam in rig.cameras
    ]
    return triangulate(rig, dets[0], dets[1], TriangulationConfig())


def test_time_constants_follow_the_camera_rate():
    cfg = TrackerConfig()
    at150 = cfg.timing(150.0)  # today's values at the default rate
    assert (at150.init_max_gap_s, at150.lost_timeout_s, at150.bounce_exclusion_s) == (
        0.035,
        0.10,
        0.008,
    )
    at25 = cfg.timing(25.0)  # frame counts rule: 2.5 and 3.5 frame periods
    assert at25.init_max_gap_s == pytest.approx(0.100)
    assert at25.lost_timeout_s == pytest.approx(0.140)
    assert at25.bounce_exclusion_s == 0.008
    assert cfg.timing(200.0) == at150
    assert BallTracker(rate_hz=25.0).timing == at25
    with pytest.raises(ValueError, match="rate_hz"):
        cfg.timing(0.0)


@pytest.mark.parametrize("fps", [25.0, 60.0, 150.0, 200.0])
def test_flight_is_tracked_with_a_valid_state_at_each_rate(fps):
    rig = default_stereo_rig(640, 512, rate_hz=fps)
    rng = np.random.default_rng(int(fps))
    traj = sample_incoming(rng)
    tracker = BallTracker(params=traj.params, rate_hz=fps)
    times = np.arange(rng.uniform(0.0, 1.0 / fps), traj.t_hit, 1.0 / fps)
    valid, last_hit, t_first, v_err = [], None, None, []
    for t in times:
        tracker.step(t, _observe(rig, traj, rng, t))
        est = tracker.estimate()
        valid.append(est.valid)
        if not est.valid:
            continue
        t_first = t if t_first is None else t_first
        p, v, _ = traj.state(est.t)
        assert est.t == t
        assert np.linalg.norm(est.p_TB - p) < 0.006  # m
        if t > t_first + 0.1:  # settled (the first velocities come from three positions)
            v_err.append(np.linalg.norm(est.v_TB - v))
        if t <= traj.t_hit - 0.1:
            hp = predict_hit(est.t, np.r_[est.p_TB, est.v_TB], est.P, est.w_B, traj.params)
            last_hit = hp if hp.valid else last_hit
    # the second frame pairs with the first to start the track, confirmed at the third update
    first = valid.index(True)
    assert first == 3
    assert all(valid[first:])  # never lost again
    # m/s; the largest errors come right after the bounce, with the spin not yet refitted
    assert np.median(v_err) < 0.06 and np.max(v_err) < 0.6
    p_h, v_h, _ = traj.hit_state()
    assert last_hit is not None
    assert np.linalg.norm(last_hit.p_TB - p_h) < 0.015  # m
    assert np.linalg.norm(last_hit.v_TB - v_h) < 0.1  # m/s
    assert abs(last_hit.t_hit - traj.t_hit) < 0.003  # s


def _run_with_gap(fps: float, missed: int) -> list[bool]:
    """Estimates' validity per frame with ``missed`` consecutive frames without detections
    from 0.25 s on (before the bounce)."""
    rig = default_stereo_rig(640, 512, rate_hz=fps)
    rng = np.random.default_rng(3)
    traj = sample_incoming(rng)
    tracker = BallTracker(params=traj.params, rate_hz=fps)
    times = np.arange(0.0, traj.t_hit, 1.0 / fps)
    k0 = int(np.searchsorted(times, 0.25))
    out = []
    for k, t in enumerate(times):
        tracker.step(t, _observe(rig, traj, rng, t, hidden=k0 <= k < k0 + missed))
        out.append(tracker.estimate().valid)
    return out


def test_track_coasts_through_three_missed_frames_at_25_fps():
    valid = _run_with_gap(25.0, missed=3)  # 0.12 s without an update at the third
    assert all(valid[valid.index(True) :])
    valid = _run_with_gap(25.0, missed=4)  # 0.20 s: past the 0.14 s timeout, dropped
    first = valid.index(True)
    assert not all(valid[first:]) and valid[-1]  # and started again


def test_perception_system_builds_its_tracker_for_the_rig_rate():
    from ttdrake.systems.perception import BallEstimatorSystem

    est = BallEstimatorSystem(default_stereo_rig(640, 512, rate_hz=25.0))
    tracker = est.CreateDefaultContext().get_abstract_state(0).get_value()
    assert tracker.rate_hz == 25.0
    assert tracker.timing == TrackerConfig().timing(25.0)
