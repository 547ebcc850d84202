"""Stereo triangulation of ball candidates with undistortion, a reprojection gate and outlier
rejection.

Every pair (left candidate, right candidate) is undistorted and triangulated: the midpoint of
the two viewing rays, refined by Gauss-Newton on the reprojection error in ideal pixels. A pair
is kept when its RMS reprojection error is below ``max_reprojection_px`` (the epipolar
constraint: two different objects rarely satisfy it), the point lies inside the working volume
in front of both cameras, and it is used once only (greedy on the reprojection error).
Remaining ambiguity (a second orange ball seen by both cameras) is resolved by the tracker's
Mahalanobis gate downstream.

Pixel noise and the gate. A detection's pixel error combines the ball detector's own error
(measured on rendered sequences: ``benchmarks/perception.py``) and the calibration's (its RMS
reprojection error; the corner RMS alone understates a ball detector's error). Both are 2-D RMS
figures (px per point, as the benchmark and OpenCV report them), so the per-axis standard
deviation is ``pixel_sigma = sqrt(detector^2 + calibration^2) / sqrt(2)``
(:func:`combined_pixel_sigma`). It scales the point covariance, and it sets the gate: a pair's
four reprojection residuals leave 4 - 3 = 1 degree of freedom, so 4 RMS^2 / sigma^2 follows
chi-square(1) and the RMS gate passing a correct pair with probability p is
``sigma * sqrt(chi2_1(p) / 4)`` (:func:`reprojection_gate`).
:meth:`TriangulationConfig.for_rig` takes the calibration's figure from the rig.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

from ttdrake.estimation import camera_kernels as ck
from ttdrake.estimation.camera_model import StereoRig
from ttdrake.estimation.detection import Detection

#: px, 2-D RMS error of the ball detector: ``detection_error_px_rms`` of
#: benchmarks/results/perception.json (rendered images at 640 x 512, sensor noise, 2 ms exposure,
#: distractors); the fast simulated cameras draw their pixel error from the same figure
DETECTOR_ERROR_RMS_PX = 0.45
#: px, 2-D RMS reprojection error assumed for a calibration that does not record it (*choose*:
#: a usable checkerboard calibration reaches 0.1 to 0.5 px; the larger end, to be safe)
UNKNOWN_CALIBRATION_RMS_PX = 0.5
#: probability that a correct pair passes the reprojection gate (Gaussian pixel noise)
GATE_PROBABILITY = 0.9999


def combined_pixel_sigma(detector_rms_px: float, calibration_rms_px: float) -> float:
    """Per-axis standard deviation (px) of a detection from the detector's 2-D RMS error and
    the calibration's 2-D RMS reprojection error (px): sqrt(det^2 + calib^2) / sqrt(2)."""
    if not (detector_rms_px >= 0.0 and calibration_rms_px >= 0.0):
        raise ValueError(
            f"pixel errors must be >= 0 px, got {detector_rms_px} and {calibration_rms_px}"
        )
    return math.hypot(detector_rms_px, calibration_rms_px) / math.sqrt(2.0)


def reprojection_gate(pixel_sigma: float, probability: float = GATE_PROBABILITY) -> float:
    """RMS reprojection threshold (px, over a pair's four coordinates) that a correct pair with
    per-axis pixel noise ``pixel_sigma`` (px) passes with ``probability``: 4 RMS^2 / sigma^2 is
    chi-square with 1 degree of freedom (4 residuals, 3 coordinates fitted)."""
    if not 0.0 < probability < 1.0:
        raise ValueError(f"probability must be in (0, 1), got {probability}")
    k = NormalDist().inv_cdf(0.5 * (1.0 + probability))  # sqrt of chi2_1's quantile
    return pixel_sigma * k / 2.0


@dataclass(frozen=True)
class TriangulationConfig:
    """Pixel noise, gate and working volume. The defaults hold for the exact (simulated) rig
    and the measured detector; :meth:`for_rig` sets them for a calibrated rig."""

    # px, per-axis pixel noise of a detection (detector and calibration): point covariance, gate
    pixel_sigma: float = combined_pixel_sigma(DETECTOR_ERROR_RMS_PX, 0.0)
    # px, RMS reprojection gate over both cameras; None: reprojection_gate(pixel_sigma, p)
    max_reprojection_px: float | None = None
    gate_probability: float = GATE_PROBABILITY  # a correct pair passes the gate this often
    volume_min: tuple[float, float, float] = (-1.5, -2.0, -0.8)  # m, in T (floor at -0.76)
    volume_max: tuple[float, float, float] = (4.5, 2.0, 2.5)  # m, in T
    gauss_newton_iterations: int = 2

    def __post_init__(self) -> None:
        if not (math.isfinite(self.pixel_sigma) and self.pixel_sigma > 0.0):
            raise ValueError(f"pixel_sigma must be > 0 px, got {self.pixel_sigma}")
        if self.max_reprojection_px is None:
            gate = reprojection_gate(self.pixel_sigma, self.gate_probability)
            object.__setattr__(self, "max_reprojection_px", gate)

    @classmethod
    def from_errors(
        cls, detector_rms_px: float, calibration_rms_px: float, **overrides
    ) -> TriangulationConfig:
        """The config for a detector's and a calibration's 2-D RMS errors (px): pixel noise
        :func:`combined_pixel_sigma`, the gate from it (``overrides``: other fields)."""
        sigma = combined_pixel_sigma(detector_rms_px, calibration_rms_px)
        return cls(pixel_sigma=sigma, **overrides)

    @classmethod
    def for_rig(
        cls, rig: StereoRig, detector_rms_px: float = DETECTOR_ERROR_RMS_PX, **overrides
    ) -> TriangulationConfig:
        """The config for a rig: its calibration's RMS (``StereoRig.calibration_rms_px``;
        ``UNKNOWN_CALIBRATION_RMS_PX`` where it was not recorded) with the detector's error."""
        calib = rig.calibration_rms_px
        calib = UNKNOWN_CALIBRATION_RMS_PX if calib is None else calib
        return cls.from_errors(detector_rms_px, calib, **overrides)


@dataclass(frozen=True)
class BallPoint:
    """A triangulated ball candidate in frame T."""

    p_TB: np.ndarray  # (3,) m
    cov: np.ndarray  # (3, 3) m^2, from the pixel noise and the viewing geometry
    reprojection_px: float  # RMS reprojection error (ideal pixels)
    uv_left: np.ndarray  # (2,) px, the detections it came from
    uv_right: np.ndarray


def _midpoint(o1, d1, o2, d2) -> np.ndarray:
    """Midpoint of the shortest segment between rays o + s d (unit d)."""
    w0 = o1 - o2
    b = d1 @ d2
    d, e = d1 @ w0, d2 @ w0
    den = max(1.0 - b * b, 1e-12)
    s = (b * e - d) / den
    t = (e - b * d) / den
    return 0.5 * (o1 + s * d1 + o2 + t * d2)


def triangulate_pair(
    rig: StereoRig, uv_ideal_l: np.ndarray, uv_ideal_r: np.ndarray, iterations: int = 2
) -> tuple[np.ndarray, float, np.ndarray]:
    """3-D point (m, T), RMS reprojection error (px) and the 4x3 stacked projection Jacobian
    for one pair of ideal (undistorted) pixels."""
    cams = rig.cameras
    uvs = (uv_ideal_l, uv_ideal_r)
    rays = []
    for cam, uv in zip(cams, uvs, strict=True):
        d_C = np.array([(uv[0] - cam.cx) / cam.fx, (uv[1] - cam.cy) / cam.fy, 1.0])
        d_T = cam.R_TC @ d_C
        rays.append((cam.p_TC, d_T / np.linalg.norm(d_T)))
    p = _midpoint(rays[0][0], rays[0][1], rays[1][0], rays[1][1])
    J = np.zeros((4, 3))
    r = np.zeros(4)
    for it in range(iterations + 1):
        for i, (cam, uv) in enumerate(zip(cams, uvs, strict=True)):
            x, y, z = cam.R_CT @ (p - cam.p_TC)
            r[2 * i] = uv[0] - (cam.fx * x / z + cam.cx)
            r[2 * i + 1] = uv[1] - (cam.fy * y / z + cam.cy)
            J[2 * i : 2 * i + 2] = cam.projection_jacobian(p)
        if it == iterations:
            break
        p = p + np.linalg.lstsq(J, r, rcond=None)[0]
    return p, float(np.sqrt(np.mean(r**2))), J


def camera_rows(rig: StereoRig) -> np.ndarray:
    """The kernels' camera table (2, 21) of a rig: fx, fy, cx, cy, R_TC (row-major), p_TC,
    distortion (k1, k2, p1, p2, k3)."""
    hit = _RIG_ROWS.get(id(rig))
    if hit is not None and hit[0] is rig:
        return hit[1]
    rows = np.array(
        [[c.fx, c.fy, c.cx, c.cy, *c.R_TC.reshape(9), *c.p_TC, *c.dist] for c in rig.cameras],
        dtype=float,
    )
    if len(_RIG_ROWS) > 16:
        _RIG_ROWS.clear()
    _RIG_ROWS[id(rig)] = (rig, rows)
    return rows


_RIG_ROWS: dict[int, tuple[StereoRig, np.ndarray]] = {}


def triangulate(
    rig: StereoRig,
    left: list[Detection],
    right: list[Detection],
    cfg: TriangulationConfig,
) -> list[BallPoint]:
    """Consistent 3-D candidates from the two cameras' detections, best (lowest reprojection
    error) first; each detection is used at most once. Undistortion and triangulation of all
    pairs are compiled (``camera_kernels.triangulate_all``: OpenCV's iterative undistortion and
    :func:`triangulate_pair`; ``triangulate_reference`` in tests/estimation/references.py is
    the cv2/numpy version the tests compare it with)."""
    if not left or not right:
        return []
    uv_l = np.array([(d.u, d.v) for d in left])
    uv_r = np.array([(d.u, d.v) for d in right])
    nl, nr = len(left), len(right)
    res = np.empty((nl * nr, 14))
    ck.triangulate_all(uv_l, uv_r, camera_rows(rig), cfg.gauss_newton_iterations, _volume(cfg), res)
    pairs = [
        (float(res[k, 1]), k // nr, k % nr)
        for k in range(nl * nr)
        if res[k, 0] > 0.0 and res[k, 1] <= cfg.max_reprojection_px
    ]
    pairs.sort()
    used_l, used_r, out = set(), set(), []
    s2 = cfg.pixel_sigma**2
    for err, a, b in pairs:
        if a in used_l or b in used_r:
            continue
        used_l.add(a)
        used_r.add(b)
        k = a * nr + b
        out.append(
            BallPoint(res[k, 2:5].copy(), res[k, 5:14].reshape(3, 3) * s2, err, uv_l[a], uv_r[b])
        )
    return out


def _volume(cfg: TriangulationConfig) -> np.ndarray:
    vol = _VOLUMES.get(cfg)
    if vol is None:
        vol = _VOLUMES[cfg] = np.array([*cfg.volume_min, *cfg.volume_max], dtype=float)
    return vol


_VOLUMES: dict[TriangulationConfig, np.ndarray] = {}
