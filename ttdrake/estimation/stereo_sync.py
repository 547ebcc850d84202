"""Pairs of frames from two cameras that are not exposed together: both brought to one time.

With a software trigger (``hardware.camera_driver``, ``trigger="software"``) the two cameras
free-run and a pair's exposures can be up to one frame period apart (6.7 ms at 150 fps, 3.3 cm
of travel at 5 m/s). Triangulating such a pair as if it were simultaneous intersects two rays
that see the ball at different places: the point is off, and as the ball moves across the
epipolar lines (the cameras stand on either side of the table, the ball flies along it) the
pair usually fails the reprojection gate and no point is made at all.

:func:`synchronise` moves the earlier camera's detections to the later camera's time before
triangulation; the pair is then measured at that later time:

- with a confirmed track, by the track's predicted motion: a detection moves by
  ``project(p(t_late)) - project(p(t_early))``, the ball's predicted image displacement (the
  prediction's error over a frame is a fraction of a millimetre);
- without one (before a track starts, or while it is tentative and its velocity, from two
  positions, can be off by metres per second), by the detection's image velocity from the
  nearest detection of the same camera's previous frame (a ball cannot have moved further than
  ``max_speed`` allows). A detection without such a partner cannot be brought to the other
  time and is left out: paired as it is, it would make a point off by the skew's travel, and a
  track started from it a velocity off by that over a frame.

Pixels are distorted image pixels (``Detection.u``, ``v``); the shift is the difference of two
distorted projections, exact to first order in the displacement. Times are seconds on one clock.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from ttdrake.estimation.camera_model import CameraModel, StereoRig
from ttdrake.estimation.detection import Detection


@dataclass(frozen=True)
class StereoSyncConfig:
    simultaneous_s: float = 1.0e-6  # s, exposures closer than this are one time
    max_speed: float = 20.0  # m/s, fastest ball (the tracker's ``init_speed`` upper end)
    nearest_m: float = 1.0  # m, closest a ball comes to a camera (largest image motion)


@dataclass(frozen=True)
class CameraFrame:
    """One camera's detections at its exposure time (s): the memory for the image velocity."""

    t: float  # s
    uv: np.ndarray  # (N, 2) px, distorted


#: the track's predicted ball position p_TB (m) at a time (s), or None without a track
Predictor = Callable[[float], np.ndarray | None]


def shifted(dets: list[Detection], duv: np.ndarray) -> list[Detection]:
    """The detections moved by duv (2,) px, or per detection (N, 2) px."""
    duv = np.broadcast_to(np.asarray(duv, dtype=float), (len(dets), 2))
    return [
        replace(d, u=d.u + float(du), v=d.v + float(dv))
        for d, (du, dv) in zip(dets, duv, strict=True)
    ]


def motion_shift(cam: CameraModel, p_from: np.ndarray, p_to: np.ndarray) -> np.ndarray:
    """Image displacement (2,) px in ``cam`` of a ball moving from p_from to p_to (m, T)."""
    uv = cam.project(np.stack([p_from, p_to]))
    return uv[1] - uv[0]


def image_velocity_moved(
    cam: CameraModel,
    dets: list[Detection],
    t: float,
    previous: CameraFrame | None,
    t_to: float,
    cfg: StereoSyncConfig,
) -> list[Detection]:
    """The detections at time t carried to t_to with their image velocity from the nearest
    detection of the camera's previous frame; those without one in reach are left out."""
    if previous is None or len(previous.uv) == 0 or not dets or t <= previous.t:
        return []
    dt = t - previous.t
    reach = cfg.max_speed * dt * max(cam.fx, cam.fy) / cfg.nearest_m  # px
    out = []
    for d in dets:
        dist = np.linalg.norm(previous.uv - (d.u, d.v), axis=1)
        j = int(np.argmin(dist))
        if dist[j] <= reach:
            out.extend(shifted([d], ((d.u, d.v) - previous.uv[j]) / dt * (t_to - t)))
    return out


def synchronise(
    rig: StereoRig,
    t_left: float,
    left: list[Detection],
    t_right: float,
    right: list[Detection],
    predict: Predictor | None,
    previous: tuple[CameraFrame | None, CameraFrame | None] = (None, None),
    cfg: StereoSyncConfig | None = None,
) -> tuple[float, list[Detection], list[Detection]]:
    """(t, left, right): the pair's detections moved to the later of the two exposure times t
    (s). ``predict`` gives a confirmed track's predicted position (None: no such track);
    ``previous`` holds each camera's previous frame, for the image velocity without it."""
    cfg = cfg or StereoSyncConfig()
    t_late = max(t_left, t_right)
    if abs(t_right - t_left) < cfg.simultaneous_s:
        return t_late, left, right
    dets = [left, right]
    c = 0 if t_left < t_right else 1  # the earlier camera
    t_early = (t_left, t_right)[c]
    cam = rig.cameras[c]
    p_early = None if predict is None else predict(t_early)
    p_late = None if predict is None else predict(t_late)
    if p_early is not None and p_late is not None:
        dets[c] = shifted(dets[c], motion_shift(cam, p_early, p_late))
    else:
        dets[c] = image_velocity_moved(cam, dets[c], t_early, previous[c], t_late, cfg)
    return t_late, dets[0], dets[1]
