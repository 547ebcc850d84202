"""Pinhole camera with OpenCV lens distortion, posed in the table frame T.

Camera frame C follows OpenCV and Drake's render cameras: origin at the optical centre, +z_C
along the optical axis, +x_C to the right of the image, +y_C down. A camera's pose is X_TC
(R_TC, p_TC): a point p_C in the camera frame is p_T = R_TC p_C + p_TC.

Pixels (u, v): u along the image columns (right), v along the rows (down), origin at the centre
of the top-left pixel (OpenCV's convention). Distortion uses OpenCV's five-coefficient model
(k1, k2, p1, p2, k3) applied to normalised coordinates.

Calibration files are JSON or YAML (chosen by the suffix) holding one entry per camera::

    cameras:
      camera_left:
        width: 1280            # px
        height: 1024           # px
        fx: ..., fy: ...       # px
        cx: ..., cy: ...       # px
        dist: [k1, k2, p1, p2, k3]
        R_TC: [[...], [...], [...]]   # rotation, camera C in table T
        p_TC: [x, y, z]               # m, camera centre in T
        rate_hz: 150.0
      camera_right: ...
    info:                      # optional: how it was made (CalibrationInfo)
      rms_left_px: ...

The schema is :class:`CalibrationFile`; :func:`load_calibration` reads it with the typed loader
of ``ttdrake.config`` (a typo or a bad value names the file and the field).

OpenCV's extrinsics. ``cv2.solvePnP`` / ``cv2.calibrateCamera`` / ``cv2.projectPoints`` describe a
camera by (K, dist, rvec, tvec), where rvec / tvec map a world point (here: frame T) into the
camera frame, x_C = R(rvec) x_T + tvec. The camera frame C above is OpenCV's, so
R_TC = R(rvec)^T and p_TC = -R(rvec)^T tvec; :meth:`CameraModel.from_opencv` and
:meth:`CameraModel.to_opencv` convert both ways.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from ttdrake.config.loader import ConfigError, load_typed, read_yaml, to_plain
from ttdrake.physics.table import TABLE_LENGTH

DEFAULT_WIDTH = 1280  # px, PointGrey Chameleon3 (FACTS.md)
DEFAULT_HEIGHT = 1024  # px
DEFAULT_RATE_HZ = 150.0  # Hz, about 150 fps (FACTS.md)

# Default lens distortion (our choice): mild barrel distortion of a wide-angle C-mount lens.
DEFAULT_DIST = (-0.08, 0.02, 0.0005, -0.0003, 0.0)

CAMERA_NAMES = ("camera_left", "camera_right")

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-9)


class OpenCvCamera(NamedTuple):
    """A camera in OpenCV's terms (``cv2.projectPoints(p_T, rvec, tvec, K, dist)``)."""

    K: np.ndarray  # (3, 3) px, intrinsic matrix (no skew)
    dist: np.ndarray  # (5,) OpenCV's (k1, k2, p1, p2, k3)
    rvec: np.ndarray  # (3,) rad, Rodrigues vector of R_CT (frame T into frame C)
    tvec: np.ndarray  # (3,) m, p_CT: the origin of T expressed in C


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics, distortion and pose X_TC of one camera."""

    name: str  # port prefix, e.g. "camera_left"
    width: int  # px
    height: int  # px
    fx: float  # px, focal length along u
    fy: float  # px, focal length along v
    cx: float  # px, principal point u
    cy: float  # px, principal point v
    dist: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)  # OpenCV (k1, k2, p1, p2, k3)
    R_TC: np.ndarray = field(default_factory=lambda: np.eye(3))  # rotation of C in T
    p_TC: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m, camera centre in T
    rate_hz: float = DEFAULT_RATE_HZ  # Hz, frame rate

    def __post_init__(self) -> None:
        R = np.asarray(self.R_TC, dtype=float).reshape(3, 3)
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0.0:
            raise ValueError(f"{self.name}: R_TC is not a rotation matrix")
        object.__setattr__(self, "R_TC", R)
        object.__setattr__(self, "p_TC", np.asarray(self.p_TC, dtype=float).reshape(3))
        object.__setattr__(self, "dist", tuple(float(d) for d in self.dist))
        if len(self.dist) != 5:
            raise ValueError(f"{self.name}: dist needs 5 coefficients (k1, k2, p1, p2, k3)")
        if self.width <= 0 or self.height <= 0 or self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"{self.name}: image size and focal lengths must be positive")
        if not self.rate_hz > 0.0:
            raise ValueError(f"{self.name}: rate_hz must be > 0")

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix (px)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @cached_property
    def _cv_intrinsics(self) -> tuple[np.ndarray, np.ndarray]:
        """K and the distortion vector for OpenCV, built once (read-only)."""
        K, dist = self.K, self.dist_coeffs
        K.setflags(write=False)
        dist.setflags(write=False)
        return K, dist

    @property
    def dist_coeffs(self) -> np.ndarray:
        return np.asarray(self.dist, dtype=float)

    @property
    def R_CT(self) -> np.ndarray:
        return self.R_TC.T

    @property
    def p_CT(self) -> np.ndarray:
        """Origin of T expressed in C (m)."""
        return -self.R_TC.T @ self.p_TC

    def to_camera(self, p_T: np.ndarray) -> np.ndarray:
        """Points (..., 3) from frame T to frame C (m)."""
        return (np.asarray(p_T, dtype=float) - self.p_TC) @ self.R_TC

    def project(self, p_T: np.ndarray, distort: bool = True) -> np.ndarray:
        """Pixel coordinates (..., 2) of points p_T (..., 3); with the lens distortion if asked."""
        p_C = self.to_camera(p_T)
        z = p_C[..., 2:3]
        xy = p_C[..., :2] / np.where(np.abs(z) > 1e-9, z, 1e-9)
        if distort:
            xy = distort_normalized(xy, self.dist)
        return np.stack([self.fx * xy[..., 0] + self.cx, self.fy * xy[..., 1] + self.cy], -1)

    def undistort_pixels(self, uv: np.ndarray) -> np.ndarray:
        """Ideal normalised image coordinates (N, 2) of distorted pixels uv (N, 2)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
        K, dist = self._cv_intrinsics
        # Iterate to convergence: OpenCV's default of 5 fixed iterations leaves visible errors
        # towards the image corners.
        out = cv2.undistortPoints(uv, K, dist, None, None, None, _UNDISTORT_CRITERIA)
        return out.reshape(-1, 2)

    def rays_T(self, uv: np.ndarray) -> np.ndarray:
        """Unit viewing directions (N, 3) in frame T through distorted pixels uv (N, 2)."""
        xy = self.undistort_pixels(uv)
        d_C = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
        d_T = d_C @ self.R_TC.T
        return d_T / np.linalg.norm(d_T, axis=1, keepdims=True)

    def projection_jacobian(self, p_T: np.ndarray) -> np.ndarray:
        """2x3 derivative of the ideal pixel position w.r.t. p_T (px/m), distortion ignored."""
        x, y, z = self.to_camera(p_T)
        J_C = np.array(
            [[self.fx / z, 0.0, -self.fx * x / z**2], [0.0, self.fy / z, -self.fy * y / z**2]]
        )
        return J_C @ self.R_CT

    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        uv = np.asarray(uv, dtype=float)
        return (
            (uv[..., 0] >= margin)
            & (uv[..., 0] <= self.width - 1 - margin)
            & (uv[..., 1] >= margin)
            & (uv[..., 1] <= self.height - 1 - margin)
        )

    @classmethod
    def from_opencv(
        cls,
        K: np.ndarray,
        rvec: np.ndarray,
        tvec: np.ndarray,
        dist: np.ndarray | None = None,
        *,
        width: int,
        height: int,
        rate_hz: float = DEFAULT_RATE_HZ,
        name: str = "camera",
    ) -> CameraModel:
        """The camera OpenCV describes by K (3x3 px), rvec / tvec (frame T into the camera
        frame: x_C = R(rvec) x_T + tvec, in m) and its distortion (None: none; 4, 5 or more
        coefficients, where those past k3 must be zero: the model has OpenCV's five).
        The image size (px) and frame rate (Hz) are not part of OpenCV's description."""
        K = np.asarray(K, dtype=float).reshape(3, 3)
        if abs(K[0, 1]) > 1e-9 * abs(K[0, 0]) or not np.allclose(K[2], (0.0, 0.0, 1.0)):
            raise ValueError(f"{name}: K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)")
        d = np.zeros(5) if dist is None else np.asarray(dist, dtype=float).ravel()
        if d.size == 4:
            d = np.append(d, 0.0)
        if d.size < 5 or np.any(d[5:] != 0.0):
            raise ValueError(
                f"{name}: distortion needs 4 or 5 coefficients (k1, k2, p1, p2[, k3]); "
                f"the rational and thin-prism terms are not modelled, got {d.size}"
            )
        R_CT, _ = cv2.Rodrigues(np.asarray(rvec, dtype=float).reshape(3, 1))
        p_CT = np.asarray(tvec, dtype=float).reshape(3)
        return cls(
            name=name,
            width=int(width),
            height=int(height),
            fx=float(K[0, 0]),
            fy=float(K[1, 1]),
            cx=float(K[0, 2]),
            cy=float(K[1, 2]),
            dist=tuple(d[:5]),
            R_TC=R_CT.T,
            p_TC=-R_CT.T @ p_CT,
            rate_hz=rate_hz,
        )

    def to_opencv(self) -> OpenCvCamera:
        """(K, dist, rvec, tvec) for OpenCV: ``cv2.projectPoints(p_T, rvec, tvec, K, dist)``
        gives :meth:`project`'s pixels."""
        rvec, _ = cv2.Rodrigues(self.R_CT)
        return OpenCvCamera(K=self.K, dist=self.dist_coeffs, rvec=rvec.ravel(), tvec=self.p_CT)

    def to_dict(self) -> dict:
        return {
            "width": int(self.width),
            "height": int(self.height),
            "fx": float(self.fx),
            "fy": float(self.fy),
            "cx": float(self.cx),
            "cy": float(self.cy),
            "dist": [float(d) for d in self.dist],
            "R_TC": [[float(a) for a in row] for row in self.R_TC],
            "p_TC": [float(a) for a in self.p_TC],
            "rate_hz": float(self.rate_hz),
        }

    def scaled(self, width: int, height: int) -> CameraModel:
        """The same lens and pose at another resolution (focal length and centre scaled)."""
        sx, sy = width / self.width, height / self.height
        return CameraModel(
            name=self.name,
            width=width,
            height=height,
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
            dist=self.dist,
            R_TC=self.R_TC,
            p_TC=self.p_TC,
            rate_hz=self.rate_hz,
        )


@dataclass(frozen=True)
class StereoRig:
    """The two ceiling cameras."""

    left: CameraModel
    right: CameraModel
    # px, 2-D RMS reprojection error of the calibration the rig came from (0: exact, a
    # simulated rig; None: not recorded); sets the triangulation's pixel noise
    calibration_rms_px: float | None = None

    @property
    def cameras(self) -> tuple[CameraModel, CameraModel]:
        return (self.left, self.right)


def distort_normalized(xy: np.ndarray, dist: tuple[float, ...]) -> np.ndarray:
    """OpenCV's radial-tangential distortion of normalised coordinates (..., 2)."""
    k1, k2, p1, p2, k3 = dist
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def look_at(p_TC: np.ndarray, target_T: np.ndarray, image_right_T: np.ndarray) -> np.ndarray:
    """R_TC of a camera at p_TC looking at target_T, with the image's +u roughly along
    ``image_right_T`` (a direction in T)."""
    z = np.asarray(target_T, float) - np.asarray(p_TC, float)
    z /= np.linalg.norm(z)
    x = np.asarray(image_right_T, float) - np.dot(image_right_T, z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def default_stereo_rig(
    width: int = DEFAULT_WIDTH,
    height: int = DEFAULT_HEIGHT,
    rate_hz: float = DEFAULT_RATE_HZ,
    dist: tuple[float, ...] = DEFAULT_DIST,
) -> StereoRig:
    """Two ceiling cameras (our choice of poses), one on each side of the table.

    Each hangs 2.6 m above the surface, 1.3 m beside the centre line, above x_T = 1.25 m, and
    looks at (1.25, 0, 0.15) m with the image's long side along the table: the view covers the
    hitting plane behind the robot's end line (x_T = -0.2 m) to beyond the opponent's end line.
    "Left" is +y_T (to the robot's left).
    """
    x_mid = 1.25
    target = np.array([x_mid, 0.0, 0.15])
    half_span = 0.5 * (TABLE_LENGTH + 0.7)  # m, x_T from -0.35 to 3.09 across the image width
    cams = []
    for name, side, right in (
        ("camera_left", 1.0, np.array([-1.0, 0.0, 0.0])),
        ("camera_right", -1.0, np.array([1.0, 0.0, 0.0])),
    ):
        p_TC = np.array([x_mid, 1.3 * side, 2.6])
        R_TC = look_at(p_TC, target, right)
        distance = float(np.linalg.norm(target - p_TC))
        f_ref = (DEFAULT_WIDTH / 2.0) * distance / half_span  # px at the reference resolution
        cams.append(
            CameraModel(
                name=name,
                width=DEFAULT_WIDTH,
                height=DEFAULT_HEIGHT,
                fx=f_ref,
                fy=f_ref,
                cx=(DEFAULT_WIDTH - 1) / 2.0 + 3.0 * side,
                cy=(DEFAULT_HEIGHT - 1) / 2.0 - 2.0 * side,
                dist=dist,
                R_TC=R_TC,
                p_TC=p_TC,
                rate_hz=rate_hz,
            ).scaled(width, height)
        )
    return StereoRig(left=cams[0], right=cams[1], calibration_rms_px=0.0)


@dataclass
class CameraCalibration:
    """One camera's entry in a calibration file: the file's schema, read by the typed loader
    (:mod:`ttdrake.config.loader`); :meth:`model` makes the :class:`CameraModel`."""

    width: int | None = None  # px, image width (required)
    height: int | None = None  # px, image height (required)
    fx: float | None = None  # px, focal length along u (required)
    fy: float | None = None  # px, focal length along v (required)
    cx: float | None = None  # px, principal point u (required)
    cy: float | None = None  # px, principal point v (required)
    dist: list[float] = field(default_factory=lambda: [0.0] * 5)  # OpenCV k1, k2, p1, p2, k3
    R_TC: list[list[float]] = field(default_factory=lambda: np.eye(3).tolist())  # C in T, rows
    p_TC: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # m, camera centre in T
    rate_hz: float = DEFAULT_RATE_HZ  # Hz, frame rate

    def model(self, name: str) -> CameraModel:
        """The camera; a ValueError naming what is missing or wrong."""
        required = ("width", "height", "fx", "fy", "cx", "cy")
        missing = [k for k in required if getattr(self, k) is None]
        if missing:
            raise ValueError(f"missing {', '.join(missing)}")
        return CameraModel(
            name=name,
            width=self.width,
            height=self.height,
            fx=self.fx,
            fy=self.fy,
            cx=self.cx,
            cy=self.cy,
            dist=tuple(self.dist),
            R_TC=np.asarray(self.R_TC, dtype=float),
            p_TC=np.asarray(self.p_TC, dtype=float),
            rate_hz=self.rate_hz,
        )


@dataclass
class CheckerboardInfo:
    """The board a calibration was made with."""

    cols: int | None = None  # inner corners per row
    rows: int | None = None  # inner corners per column
    square_m: float | None = None  # m, side of a square


@dataclass
class CalibrationInfo:
    """What ``ttdrake calibrate`` records beside the cameras (not used to build the rig)."""

    rms_left_px: float | None = None  # px, RMS reprojection error of the left camera
    rms_right_px: float | None = None  # px, of the right camera
    rms_stereo_px: float | None = None  # px, of the stereo fit
    board: CheckerboardInfo | None = None  # the checkerboard


@dataclass
class CalibrationFile:
    """The schema of a calibration file (see the module docstring)."""

    cameras: dict[str, CameraCalibration] = field(default_factory=dict)  # by port prefix
    info: CalibrationInfo | None = None  # how it was made


def save_calibration(path: str | Path, rig: StereoRig, extra: dict | None = None) -> None:
    """Write the rig to a JSON (``.json``) or YAML (``.yaml`` / ``.yml``) calibration file.
    ``extra`` is the file's ``info`` (:class:`CalibrationInfo` fields; checked before writing)."""
    path = Path(path)
    data: dict = {"cameras": {cam.name: cam.to_dict() for cam in rig.cameras}}
    if extra:
        load_typed(CalibrationInfo, extra, where=f"{path} info")
        data["info"] = to_plain(extra)
    if path.suffix.lower() in (".yaml", ".yml"):
        import yaml

        text = yaml.safe_dump(data, sort_keys=False, default_flow_style=None)
    else:
        text = json.dumps(data, indent=2)
    path.write_text(text)


def calibration_rms(info: CalibrationInfo | None) -> float | None:
    """The largest RMS reprojection error (px) a calibration recorded (left, right, stereo), or
    None where it recorded none."""
    if info is None:
        return None
    values = [info.rms_left_px, info.rms_right_px, info.rms_stereo_px]
    values = [float(v) for v in values if v is not None]
    return max(values) if values else None


def load_calibration(path: str | Path) -> StereoRig:
    """Read a calibration file written by :func:`save_calibration` (JSON or YAML) with the typed
    loader: an unknown key, a bad value or a missing camera is a ``ConfigError`` naming the file
    and the field (``cameras.camera_left.fx``). The rig's ``calibration_rms_px`` is the largest
    RMS the file's ``info`` records (None without one)."""
    where = str(path)
    calib = load_typed(CalibrationFile, read_yaml(path), where=where)
    for name in calib.cameras:
        if name not in CAMERA_NAMES:
            raise ConfigError(where, f"cameras.{name}", f"unknown camera; known: {CAMERA_NAMES}")
    cams = []
    for name in CAMERA_NAMES:
        if name not in calib.cameras:
            raise ConfigError(where, "cameras", f"missing camera {name!r}")
        try:
            cams.append(calib.cameras[name].model(name))
        except ValueError as exc:
            raise ConfigError(where, f"cameras.{name}", str(exc)) from exc
    return StereoRig(left=cams[0], right=cams[1], calibration_rms_px=calibration_rms(calib.info))
