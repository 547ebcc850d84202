"""Detection on Drake-rendered images with lens distortion applied by cv2.remap."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

pytest.importorskip("pydrake")

from references import orange_mask, refine_reference  # noqa: E402

from ttdrake.estimation.camera_model import default_stereo_rig  # noqa: E402
from ttdrake.estimation.detection import (  # noqa: E402
    DetectorConfig,
    _orange_mask_u8,
    _subsample,
    detect,
    refine,
)
from ttdrake.estimation.image_effects import (  # noqa: E402
    ImageEffectsConfig,
    degrade,
    distortion_maps,
)
from ttdrake.systems.camera_sim import SceneRenderer  # noqa: E402


def test_detections_follow_distorted_projection_and_ignore_hand():
    rig = default_stereo_rig(480, 384)
    renderer = SceneRenderer(rig)
    maps = {c.name: distortion_maps(c, renderer.scene.margins[c.name]) for c in rig.cameras}
    effects = ImageEffectsConfig(noise_sigma=4.0, exposure_s=0.0, drop_probability=0.0)
    rng = np.random.default_rng(2)
    errors, distorted_shift = [], []
    for p in ([-0.15, 0.5, 0.3], [2.6, -0.6, 0.1], [1.0, 0.0, 0.4]):
        p = np.array(p)
        # a skin-coloured hand-like blob in view must not be detected
        imgs = renderer.render({"ball": p, "hand": np.array([1.4, 0.9, 0.2])})
        for cam in rig.cameras:
            img = degrade(
                imgs[cam.name], cam, renderer.scene.margins[cam.name], maps[cam.name], effects, rng
            )
            dets = detect(img, DetectorConfig())
            assert len(dets) == 1
            errors.append(np.hypot(*(dets[0].uv - cam.project(p))))
            distorted_shift.append(np.hypot(*(cam.project(p) - cam.project(p, distort=False))))
    # px, against the distorted projection; the ball is about 5 px across at 480 x 384
    assert max(errors) < 0.8 and np.median(errors) < 0.35
    assert max(distorted_shift) > 3.0  # px: the distortion is large enough to matter


def test_core_search_matches_exhaustive_search_under_heavy_noise():
    """The whole-image search on blob cores finds the ball the exhaustive search finds (25 DN
    noise makes hundreds of single-pixel colour blobs), at the same sub-pixel centre."""
    rig = default_stereo_rig(640, 512)
    renderer = SceneRenderer(rig)
    maps = {c.name: distortion_maps(c, renderer.scene.margins[c.name]) for c in rig.cameras}
    effects = ImageEffectsConfig(noise_sigma=25.0, exposure_s=0.0, drop_probability=0.0)
    rng = np.random.default_rng(7)
    cfg, exhaustive = DetectorConfig(), DetectorConfig(search_core=False)
    # the last ball is cut by the right camera's image edge
    for p in ([2.9, 0.6, 0.2], [-0.1, -0.4, 0.5], [1.3, 0.2, 0.1], [3.02, -0.2, 0.25]):
        p = np.array(p)
        imgs = renderer.render({"ball": p, "distractor_ball": np.array([0.8, -0.5, 0.02])})
        for cam in rig.cameras:
            img = degrade(
                imgs[cam.name], cam, renderer.scene.margins[cam.name], maps[cam.name], effects, rng
            )
            uv = cam.project(p)
            # the ball: the largest detection near the projection (detections are largest
            # first; the exhaustive search may add noise specks of a few pixels next to it)
            a = [d for d in detect(img, cfg) if np.hypot(*(d.uv - uv)) < 3.0][:1]
            b = [d for d in detect(img, exhaustive) if np.hypot(*(d.uv - uv)) < 3.0][:1]
            assert len(a) == len(b)
            if cam.in_image(uv, 2.0):
                assert len(a) == 1 and a[0].area > 10.0
            for da, db in zip(a, b, strict=True):
                assert np.hypot(*(da.uv - db.uv)) < 1e-6
            # the compiled refinement against cv2 components + numpy weights, on the ball and
            # on windows of noise (float64 against float32 weights: 1e-5 px)
            for c in (uv, uv + [30.0, -20.0], rng.uniform([20, 20], [620, 490])):
                ra = refine(img, c[0], c[1], 14, cfg)
                rb = refine_reference(img, c[0], c[1], 14, cfg)
                assert (ra is None) == (rb is None)
                if ra is not None:
                    assert abs(ra.u - rb.u) < 1e-5 and abs(ra.v - rb.v) < 1e-5
                    assert ra.area == rb.area


def test_mask_and_subsampling_match_numpy():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (512, 640, 3), dtype=np.uint8)
    np.testing.assert_array_equal(_subsample(img, 2), img[::2, ::2])
    np.testing.assert_array_equal(_subsample(img[:, :639], 2), img[::2, :639:2])
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
    cfg = DetectorConfig()
    np.testing.assert_array_equal(_orange_mask_u8(hsv, cfg) > 0, orange_mask(hsv, cfg))


def test_rgba_input_gives_the_same_detections():
    rng = np.random.default_rng(3)
    img = rng.integers(0, 90, (512, 640, 3), dtype=np.uint8)
    cv2.circle(img, (200, 150), 4, (255, 107, 0), -1)
    cv2.circle(img, (401, 330), 3, (240, 100, 10), -1)
    rgba = np.dstack([img, np.full(img.shape[:2], 255, np.uint8)])
    cfg = DetectorConfig()
    for rois in (None, [(201.0, 149.0, 14.0)]):
        a, b = detect(img, cfg, rois), detect(rgba, cfg, rois)
        assert len(a) == len(b) >= 1
        for da, db in zip(a, b, strict=True):
            assert (da.u, da.v, da.area) == (db.u, db.v, db.area)
