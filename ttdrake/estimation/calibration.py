"""Stereo calibration from checkerboard images (OpenCV) and the cameras' pose in the table frame.

- :func:`find_corners`: inner corners of a checkerboard in an RGB image (sub-pixel).
- :func:`calibrate_stereo`: per-camera intrinsics and distortion (``cv2.calibrateCamera``), then
  the right camera's pose relative to the left (``cv2.stereoCalibrate`` with the intrinsics
  fixed). Frame conventions: ``R_RL``, ``p_RL`` map a point from the left camera frame L to the
  right camera frame R (p_R = R_RL p_L + p_RL), which is OpenCV's (R, T).
- :func:`rig_pose_in_table`: the stereo pair's pose in T from boards lying at several known poses
  on the table, seen by either camera: one least-squares fit of X_TL to every corner's
  reprojection in both cameras, the right camera held at the stereo extrinsics. Why: one board
  (63 x 36 cm) seen from 2.8 m fixes the camera's orientation only to its corners' error over
  the board's extent; 0.9-1.0 px on a board lying flat (seen at a grazing angle) gave 0.6-0.8
  deg and 25-60 mm of camera position, 26.5 mm median error of a triangulated ball in T
  (benchmarks/perception.py --realistic-only). Boards spread over the table, both cameras'
  views and the stereo constraint shrink it (measured in that benchmark's ``calibration``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ttdrake.estimation.camera_model import CameraModel, StereoRig


@dataclass(frozen=True)
class Checkerboard:
    """A planar checkerboard; its frame F has the first inner corner at the origin, x along
    the columns of inner corners, y along the rows, z out of the board's back (OpenCV)."""

    cols: int = 8  # inner corners per row (even: with odd rows the orientation is unique)
    rows: int = 5  # inner corners per column
    square: float = 0.09  # m, side of one square

    def object_points(self) -> np.ndarray:
        """(rows * cols, 3) corner positions in F (m), OpenCV's row-major order."""
        gx, gy = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        pts = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], 1) * self.square
        return pts.astype(np.float32)


def find_corners(image_rgb: np.ndarray, board: Checkerboard) -> np.ndarray | None:
    """(N, 2) sub-pixel inner-corner pixels, or None if the board is not found."""
    gray = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2GRAY)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(gray, (board.cols, board.rows), flags=flags)
    if not ok:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
    corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), criteria)
    return corners.reshape(-1, 2).astype(np.float64)


@dataclass(frozen=True)
class StereoCalibration:
    K_left: np.ndarray  # 3x3 px
    dist_left: np.ndarray  # (5,)
    K_right: np.ndarray
    dist_right: np.ndarray
    R_RL: np.ndarray  # 3x3, left camera frame to right camera frame
    p_RL: np.ndarray  # (3,) m, origin of L in R... as OpenCV's T: p_R = R_RL p_L + p_RL
    rms_left_px: float
    rms_right_px: float
    rms_stereo_px: float
    image_size: tuple[int, int]  # (width, height) px


def calibrate_stereo(
    corners_left: list[np.ndarray],
    corners_right: list[np.ndarray],
    board: Checkerboard,
    image_size: tuple[int, int],
) -> StereoCalibration:
    """Calibrate from views where both cameras found the board (lists of equal length)."""
    if len(corners_left) != len(corners_right) or len(corners_left) < 3:
        raise ValueError("calibrate_stereo needs at least 3 views seen by both cameras")
    obj = [board.object_points() for _ in corners_left]
    il = [c.astype(np.float32).reshape(-1, 1, 2) for c in corners_left]
    ir = [c.astype(np.float32).reshape(-1, 1, 2) for c in corners_right]
    # k3 is fixed at 0: with boards that do not reach the corners it trades off against k1, f
    flags = cv2.CALIB_FIX_K3
    rms_l, K_l, d_l, _, _ = cv2.calibrateCamera(obj, il, image_size, None, None, flags=flags)
    rms_r, K_r, d_r, _, _ = cv2.calibrateCamera(obj, ir, image_size, None, None, flags=flags)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 200, 1e-9)
    rms_s, K_l, d_l, K_r, d_r, R, T, _, _ = cv2.stereoCalibrate(
        obj,
        il,
        ir,
        K_l,
        d_l,
        K_r,
        d_r,
        image_size,
        criteria=criteria,
        flags=cv2.CALIB_FIX_INTRINSIC,
    )
    return StereoCalibration(
        K_left=K_l,
        dist_left=d_l.ravel()[:5],
        K_right=K_r,
        dist_right=d_r.ravel()[:5],
        R_RL=R,
        p_RL=T.ravel(),
        rms_left_px=float(rms_l),
        rms_right_px=float(rms_r),
        rms_stereo_px=float(rms_s),
        image_size=tuple(image_size),
    )


def rig_pose_in_table(
    calib: StereoCalibration,
    views: list[tuple[np.ndarray | None, np.ndarray | None, np.ndarray, np.ndarray]],
    board: Checkerboard,
) -> tuple[np.ndarray, np.ndarray]:
    """(R_TL, p_TL) of the left camera from boards lying at known poses on the table.

    ``views``: per placement (corners in the left image or None, corners in the right image or
    None, R_TF, p_TF). Minimises the reprojection error of every corner found, in both cameras,
    over X_TL, with the right camera at the stereo extrinsics (``calib.R_RL``, ``p_RL``); started
    from ``cv2.solvePnP`` on the left camera's corners of all placements (points in T). Raises
    ValueError without at least one placement seen by the left camera."""
    from scipy.optimize import least_squares

    obj_F = board.object_points().astype(np.float64)
    left, right = [], []
    for c_left, c_right, R_TF, p_TF in views:
        p_T = obj_F @ np.asarray(R_TF, float).T + np.asarray(p_TF, float)
        if c_left is not None:
            left.append((p_T, np.asarray(c_left, float)))
        if c_right is not None:
            right.append((p_T, np.asarray(c_right, float)))
    if not left:
        raise ValueError("rig_pose_in_table needs a board on the table seen by the left camera")
    P_left = np.concatenate([p for p, _ in left])
    uv_left = np.concatenate([c for _, c in left])
    ok, rvec, tvec = cv2.solvePnP(
        P_left, uv_left, calib.K_left, calib.dist_left, flags=cv2.SOLVEPNP_ITERATIVE
    )
    if not ok:
        raise RuntimeError("solvePnP failed on the boards on the table")
    R_RL, p_RL = np.asarray(calib.R_RL, float), np.asarray(calib.p_RL, float).ravel()
    P_right = np.concatenate([p for p, _ in right]) if right else np.zeros((0, 3))
    uv_right = np.concatenate([c for _, c in right]) if right else np.zeros((0, 2))

    def residuals(x: np.ndarray) -> np.ndarray:
        rv, tv = x[:3], x[3:]
        uv = cv2.projectPoints(P_left, rv, tv, calib.K_left, calib.dist_left)[0][:, 0]
        out = [uv - uv_left]
        if len(P_right):
            R_LT, _ = cv2.Rodrigues(rv)
            rv_r, _ = cv2.Rodrigues(R_RL @ R_LT)
            tv_r = R_RL @ tv + p_RL
            uv = cv2.projectPoints(P_right, rv_r, tv_r, calib.K_right, calib.dist_right)[0][:, 0]
            out.append(uv - uv_right)
        return np.concatenate(out).ravel()

    fit = least_squares(residuals, np.concatenate([rvec.ravel(), tvec.ravel()]), method="lm")
    R_LT, _ = cv2.Rodrigues(fit.x[:3])
    R_TL = R_LT.T
    p_TL = -R_TL @ fit.x[3:]
    return R_TL, p_TL


def triangulation_bias(true_rig: StereoRig, rig: StereoRig) -> np.ndarray:
    """3-D errors (m) of ``rig`` (a calibration) triangulating the exact, distorted pixels of
    ``true_rig`` (the cameras it was calibrated from) on a grid over the flight volume (x_T -0.2
    to 3 m, |y_T| <= 0.7 m, 0.05 to 0.6 m above the table), with no gate: the error in T that
    the calibration alone leaves, whatever its camera poses' own errors (a stereo pair can be
    off together and still triangulate well)."""
    from ttdrake.estimation.detection import Detection
    from ttdrake.estimation.triangulation import TriangulationConfig, triangulate

    grid = np.meshgrid(np.linspace(-0.2, 3.0, 17), np.linspace(-0.7, 0.7, 8), [0.05, 0.3, 0.6])
    points = np.stack([g.ravel() for g in grid], 1)
    cfg = TriangulationConfig(max_reprojection_px=np.inf)
    errors = []
    for p in points:
        uv = [cam.project(p) for cam in true_rig.cameras]
        found = triangulate(rig, [Detection(*uv[0], 1.0, 1.0)], [Detection(*uv[1], 1.0, 1.0)], cfg)
        if found:
            errors.append(float(np.linalg.norm(found[0].p_TB - p)))
    return np.array(errors)


def rig_from_calibration(
    calib: StereoCalibration,
    X_TL: tuple[np.ndarray, np.ndarray],
    rate_hz: float,
) -> StereoRig:
    """A StereoRig from the stereo calibration and the left camera's pose in T (R_TL, p_TL);
    the right camera's pose follows from the stereo extrinsics. Its ``calibration_rms_px`` is
    the largest of the three RMS reprojection errors (sets the triangulation's pixel noise)."""
    R_TL, p_TL = X_TL
    R_LR = calib.R_RL.T
    p_LR = -R_LR @ calib.p_RL  # right camera centre in L
    R_TR = R_TL @ R_LR
    p_TR = p_TL + R_TL @ p_LR
    w, h = calib.image_size

    def cam(name, K, d, R, p):
        return CameraModel(
            name=name,
            width=w,
            height=h,
            fx=K[0, 0],
            fy=K[1, 1],
            cx=K[0, 2],
            cy=K[1, 2],
            dist=tuple(d),
            R_TC=R,
            p_TC=p,
            rate_hz=rate_hz,
        )

    return StereoRig(
        left=cam("camera_left", calib.K_left, calib.dist_left, R_TL, p_TL),
        right=cam("camera_right", calib.K_right, calib.dist_right, R_TR, p_TR),
        calibration_rms_px=max(calib.rms_left_px, calib.rms_right_px, calib.rms_stereo_px),
    )
