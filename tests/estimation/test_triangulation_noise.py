"""Triangulation pixel noise and gates from the detector's measured error and the calibration's
RMS: the chi-square gate holds its probability, a fixed 0.5 px / 2 px setting fails real 2 px
noise, the derived one does not and still rejects wrong pairs, and the rig's calibration RMS
reaches the triangulator the perception diagram builds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ttdrake.estimation.calibration import StereoCalibration, rig_from_calibration
from ttdrake.estimation.camera_model import default_stereo_rig, load_calibration, save_calibration
from ttdrake.estimation.detection import Detection
from ttdrake.estimation.ekf import CHI2_3_999
from ttdrake.estimation.triangulation import (
    DETECTOR_ERROR_RMS_PX,
    UNKNOWN_CALIBRATION_RMS_PX,
    TriangulationConfig,
    combined_pixel_sigma,
    reprojection_gate,
    triangulate,
)

RIG = default_stereo_rig(640, 512)
#: the settings before pixel noise and gate were derived (fixed numbers)
FIXED = TriangulationConfig(pixel_sigma=0.5, max_reprojection_px=2.0)


def _points(rng: np.random.Generator, n: int) -> np.ndarray:
    """Ball positions (m, T) over the table and the hitting region, seen by both cameras."""
    return rng.uniform((-0.2, -0.7, 0.05), (2.9, 0.7, 0.8), (n, 3))


def _observe(p: np.ndarray, sigma_px: float, rng: np.random.Generator) -> list[list[Detection]]:
    """One detection per camera: the distorted projection plus Gaussian pixel noise."""
    out = []
    for cam in RIG.cameras:
        uv = cam.project(p) + rng.normal(0.0, sigma_px, 2)
        out.append([Detection(uv[0], uv[1], 40.0, 3.5)])
    return out


def _rejections(
    cfg: TriangulationConfig, sigma_px: float, n: int, seed: int
) -> tuple[float, float]:
    """Share of good measurements (pixel noise sigma_px per axis) that the reprojection gate
    rejects, and share of all that the tracker's Mahalanobis gate (chi-square 3, 99.9 %) would
    reject against the true position with the point covariance (the triangulation's share
    included: a point that is not produced is not used)."""
    rng = np.random.default_rng(seed)
    gate = mahal = 0
    for p in _points(rng, n):
        pts = triangulate(RIG, *_observe(p, sigma_px, rng), cfg)
        if not pts:
            gate += 1
            mahal += 1
            continue
        e = pts[0].p_TB - p
        mahal += float(e @ np.linalg.solve(pts[0].cov, e)) > CHI2_3_999
    return gate / n, mahal / n


def test_combined_sigma_and_gate_formulas():
    # 2-D RMS errors in, per-axis standard deviation out
    assert combined_pixel_sigma(0.3, 0.4) == pytest.approx(0.5 / math.sqrt(2.0))
    assert combined_pixel_sigma(DETECTOR_ERROR_RMS_PX, 0.0) == pytest.approx(0.45 / math.sqrt(2))
    # chi-square(1): P(|z| < 1.959964) = 0.95, RMS over 4 coordinates = sigma |z| / 2
    assert reprojection_gate(1.0, 0.95) == pytest.approx(1.959964 / 2.0, rel=1e-6)
    cfg = TriangulationConfig.from_errors(0.6, 0.8)
    assert cfg.pixel_sigma == pytest.approx(1.0 / math.sqrt(2.0))
    assert cfg.max_reprojection_px == pytest.approx(reprojection_gate(cfg.pixel_sigma))
    # an explicit gate is kept
    assert TriangulationConfig(pixel_sigma=1.0, max_reprojection_px=5.0).max_reprojection_px == 5.0
    with pytest.raises(ValueError):
        combined_pixel_sigma(-0.1, 0.2)


def test_gate_rejects_the_chi_square_share_of_good_pairs():
    """Monte Carlo on the real rig (lens distortion, undistortion, Gauss-Newton): with Gaussian
    pixel noise, the gate for p = 0.95 rejects about 5 % of correct pairs (1 degree of freedom;
    a gate built for 4 would reject under 1 %, one for 0 would reject all)."""
    sigma = 1.0
    cfg = TriangulationConfig(pixel_sigma=sigma, gate_probability=0.95)
    rejected, _ = _rejections(cfg, sigma, 2000, seed=1)
    assert 0.035 < rejected < 0.065


def test_two_px_noise_fails_fixed_settings_not_derived_ones():
    """A detector with 2 px (per axis) of real error: the fixed settings (0.5 px noise, 2 px
    gate) reject good measurements, most of them at the tracker's gate (the point covariance is
    16 times too small); the settings derived from the measured error reject almost none."""
    sigma = 2.0
    derived = TriangulationConfig.from_errors(sigma * math.sqrt(2.0), 0.0)
    assert derived.pixel_sigma == pytest.approx(sigma)
    gate_fixed, mahal_fixed = _rejections(FIXED, sigma, 1500, seed=2)
    gate_derived, mahal_derived = _rejections(derived, sigma, 1500, seed=2)
    assert gate_fixed > 0.03  # about 5 %: P(|z| > 2) with 1 degree of freedom
    assert mahal_fixed > 0.5  # about 76 %
    assert gate_derived < 0.005
    assert mahal_derived < 0.01  # about 0.1 % (the gate's 99.9 %)


def test_derived_gate_still_rejects_wrong_pairs():
    """Two balls, 2 px noise, the derived (wider) gate: a left detection paired with a right
    detection of the other ball gives a point only where the two lie near one epipolar line
    (no gate can tell those apart), and with both balls in view the triangulator returns the two
    true pairs, each within its covariance, almost always."""
    cfg = TriangulationConfig.from_errors(2.0 * math.sqrt(2.0), 0.0)
    rng = np.random.default_rng(4)
    n, wrong_kept, both_right = 200, 0, 0
    for _ in range(n):
        p, q = _points(rng, 2)
        obs_p, obs_q = _observe(p, 2.0, rng), _observe(q, 2.0, rng)
        wrong_kept += len(triangulate(RIG, obs_p[0], obs_q[1], cfg))
        wrong_kept += len(triangulate(RIG, obs_q[0], obs_p[1], cfg))
        pts = triangulate(RIG, obs_p[0] + obs_q[0], obs_q[1] + obs_p[1], cfg)
        right = 0
        for truth in (p, q):
            d2 = [float((pt.p_TB - truth) @ np.linalg.solve(pt.cov, pt.p_TB - truth)) for pt in pts]
            right += bool(d2) and min(d2) < 25.0  # chi-square 3: p = 1 - 1.5e-5
        both_right += right == 2
    assert wrong_kept / (2 * n) < 0.05
    assert both_right / n > 0.95


def test_rig_calibration_rms_sets_the_pixel_noise(tmp_path):
    # the default (simulated, exact) rig: detector error only, the config's defaults
    assert RIG.calibration_rms_px == 0.0
    assert TriangulationConfig.for_rig(RIG) == TriangulationConfig()
    # a calibration file's recorded RMS (the largest of left, right, stereo)
    path = tmp_path / "rig.yaml"
    save_calibration(path, RIG, extra={"rms_left_px": 0.3, "rms_right_px": 0.8})
    rig = load_calibration(path)
    assert rig.calibration_rms_px == pytest.approx(0.8)
    cfg = TriangulationConfig.for_rig(rig)
    assert cfg.pixel_sigma == pytest.approx(math.hypot(DETECTOR_ERROR_RMS_PX, 0.8) / math.sqrt(2))
    assert cfg.max_reprojection_px == pytest.approx(reprojection_gate(cfg.pixel_sigma))
    # a file without it: the conservative assumption
    save_calibration(path, RIG)
    unknown = TriangulationConfig.for_rig(load_calibration(path))
    assert unknown.pixel_sigma == pytest.approx(
        combined_pixel_sigma(DETECTOR_ERROR_RMS_PX, UNKNOWN_CALIBRATION_RMS_PX)
    )
    # straight from the stereo calibration
    calib = StereoCalibration(
        K_left=RIG.left.K,
        dist_left=np.zeros(5),
        K_right=RIG.right.K,
        dist_right=np.zeros(5),
        R_RL=RIG.right.R_TC.T @ RIG.left.R_TC,
        p_RL=RIG.right.R_TC.T @ (RIG.left.p_TC - RIG.right.p_TC),
        rms_left_px=0.21,
        rms_right_px=0.25,
        rms_stereo_px=0.4,
        image_size=(640, 512),
    )
    from_calib = rig_from_calibration(calib, (RIG.left.R_TC, RIG.left.p_TC), 150.0)
    assert from_calib.calibration_rms_px == pytest.approx(0.4)
    np.testing.assert_allclose(from_calib.right.p_TC, RIG.right.p_TC, atol=1e-12)


def test_perception_diagram_triangulator_uses_the_rig(tmp_path):
    pytest.importorskip("pydrake")
    from pydrake.common.value import AbstractValue
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantValueSource

    from ttdrake.systems.perception import add_perception

    path = tmp_path / "rig.json"
    save_calibration(path, RIG, extra={"rms_stereo_px": 0.6})
    rig = load_calibration(path)
    builder = DiagramBuilder()
    src = builder.AddSystem(ConstantValueSource(AbstractValue.Make(([], []))))
    systems = add_perception(builder, rig, None, detections_port=src.get_output_port())
    assert systems["triangulator"].config == TriangulationConfig.for_rig(rig)
    assert systems["triangulator"].config.pixel_sigma == pytest.approx(
        combined_pixel_sigma(DETECTOR_ERROR_RMS_PX, 0.6)
    )
