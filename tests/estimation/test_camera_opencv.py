"""``CameraModel`` from and to OpenCV's (K, dist, rvec, tvec): round trips, and OpenCV's own
projection (``cv2.projectPoints``) and pose recovery (``cv2.solvePnP``) agree with the model."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ttdrake.estimation.camera_model import CameraModel, default_stereo_rig

RIG = default_stereo_rig(640, 512)


def _points_in_view(cam: CameraModel, rng: np.random.Generator, n: int) -> np.ndarray:
    """n points (m, T) in front of the camera whose projections fall inside the image."""
    out = []
    while len(out) < n:
        p = rng.uniform((-0.5, -1.0, -0.2), (3.2, 1.0, 1.2), (4 * n, 3))
        ok = (cam.to_camera(p)[:, 2] > 0.3) & cam.in_image(cam.project(p))
        out.extend(p[ok])
    return np.array(out[:n])


@pytest.mark.parametrize("index", [0, 1])
def test_projectpoints_with_exported_parameters_matches_model(index):
    cam = RIG.cameras[index]
    K, dist, rvec, tvec = cam.to_opencv()
    p_T = _points_in_view(cam, np.random.default_rng(index), 200)
    uv_cv, _ = cv2.projectPoints(p_T, rvec, tvec, K, dist)
    np.testing.assert_allclose(uv_cv.reshape(-1, 2), cam.project(p_T), rtol=0, atol=1e-8)
    # OpenCV's convention: tvec is the table origin in the camera frame, R(rvec) = R_CT
    np.testing.assert_allclose(cv2.Rodrigues(rvec)[0], cam.R_TC.T, atol=1e-12)
    np.testing.assert_allclose(tvec, -cam.R_TC.T @ cam.p_TC, atol=1e-12)


def test_round_trip_model_to_opencv_and_back():
    for cam in RIG.cameras:
        K, dist, rvec, tvec = cam.to_opencv()
        size = dict(width=cam.width, height=cam.height, rate_hz=cam.rate_hz, name=cam.name)
        back = CameraModel.from_opencv(K, rvec, tvec, dist, **size)
        assert back.name == cam.name and (back.width, back.height) == (cam.width, cam.height)
        assert back.rate_hz == cam.rate_hz
        np.testing.assert_allclose(back.K, cam.K, rtol=0, atol=1e-12)
        np.testing.assert_allclose(back.dist, cam.dist, rtol=0, atol=0)
        np.testing.assert_allclose(back.R_TC, cam.R_TC, rtol=0, atol=1e-12)
        np.testing.assert_allclose(back.p_TC, cam.p_TC, rtol=0, atol=1e-12)


def test_round_trip_opencv_to_model_and_back():
    rng = np.random.default_rng(7)
    for _ in range(20):
        axis = rng.normal(size=3)
        rvec = axis / np.linalg.norm(axis) * rng.uniform(0.1, 3.0)  # |angle| < pi: unique
        tvec = rng.uniform(-2.0, 2.0, 3)
        K = np.array(
            [[rng.uniform(300, 900), 0, 320.5], [0, rng.uniform(300, 900), 250.0], [0, 0, 1]]
        )
        dist = rng.normal(0.0, [0.05, 0.01, 0.001, 0.001, 0.001])
        cam = CameraModel.from_opencv(K, rvec, tvec, dist, width=640, height=512)
        K2, dist2, rvec2, tvec2 = cam.to_opencv()
        np.testing.assert_allclose(K2, K, rtol=0, atol=1e-12)
        np.testing.assert_allclose(dist2, dist, rtol=0, atol=0)
        np.testing.assert_allclose(rvec2, rvec, rtol=0, atol=1e-9)
        np.testing.assert_allclose(tvec2, tvec, rtol=0, atol=1e-12)
        # the camera centre: where x_C = 0, i.e. x_T = -R^T tvec
        R = cv2.Rodrigues(rvec)[0]
        np.testing.assert_allclose(cam.p_TC, -R.T @ tvec, atol=1e-12)


def test_solvepnp_pose_gives_the_camera_back():
    """OpenCV's pose estimate of points seen by the camera, read with ``from_opencv``, is the
    camera (the extrinsics convention, checked through OpenCV's own solver)."""
    cam = RIG.left
    K, dist, _, _ = cam.to_opencv()
    p_T = _points_in_view(cam, np.random.default_rng(3), 30)
    ok, rvec, tvec = cv2.solvePnP(p_T, cam.project(p_T), K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    assert ok
    back = CameraModel.from_opencv(K, rvec, tvec, dist, width=cam.width, height=cam.height)
    np.testing.assert_allclose(back.R_TC, cam.R_TC, atol=1e-7)
    np.testing.assert_allclose(back.p_TC, cam.p_TC, atol=1e-6)  # m


def test_from_opencv_distortion_lengths_and_skew():
    K = RIG.left.K
    rvec, tvec = np.zeros(3), np.array([0.0, 0.0, 2.0])
    four = CameraModel.from_opencv(K, rvec, tvec, [0.1, 0.01, 0.001, 0.002], width=640, height=512)
    assert four.dist == (0.1, 0.01, 0.001, 0.002, 0.0)
    none = CameraModel.from_opencv(K, rvec, tvec, width=640, height=512)
    assert none.dist == (0.0,) * 5
    eight = [0.1, 0.01, 0.001, 0.002, 0.0003, 0.0, 0.0, 0.0]  # rational terms zero: accepted
    assert CameraModel.from_opencv(K, rvec, tvec, eight, width=640, height=512).dist[4] == 0.0003
    with pytest.raises(ValueError, match="rational"):
        CameraModel.from_opencv(K, rvec, tvec, [0.1, 0, 0, 0, 0, 0.2, 0, 0], width=640, height=512)
    skewed = K.copy()
    skewed[0, 1] = 2.0
    with pytest.raises(ValueError, match="no skew"):
        CameraModel.from_opencv(skewed, rvec, tvec, width=640, height=512)
