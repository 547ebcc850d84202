"""Stereo camera driver on OpenCV capture, with capture timestamps and left/right pairing.

A :class:`CaptureSource` reads one camera from

- a device index (``0``, ``1``: a live camera through ``cv2.VideoCapture``),
- a video file (anything ``cv2.VideoCapture`` opens), or
- a folder of images (``.png``, ``.jpg``, ``.jpeg``, ``.bmp``, ``.tif``, ``.tiff``; read in
  name order).

Every frame carries a capture time on ``time.monotonic`` (s), the clock the RSI driver stamps joint
states with, so the estimator can line images and arm states up:

- live cameras: the time ``grab()`` returned, minus ``latency_s``, the known exposure and transfer
  latency of the camera (measure it once, e.g. by filming the RSI-driven arm or an LED blinking on
  a known clock; for a 1.3 MP Chameleon3 at 150 fps it is a few milliseconds);
- files and folders: ``t_origin`` plus the frame's time in the recording (the file's own frame
  time, or ``index / fps`` for folders). Both cameras of a pair share ``t_origin``.

Pairing (:class:`StereoCameraDriver`): with ``trigger="software"`` the driver grabs both cameras
back to back and pairs frames whose capture times are within ``max_skew_s``, dropping the older
frame of a pair that is too far apart. Software pairing leaves the exposures up to one frame period
apart; at 5 m/s a 1 ms skew is 5 mm of ball travel. The closed loop's estimator takes each
camera's capture time (the hardware plant's ``stereo.capture_times``) and moves the earlier
camera's detections to the later time before triangulating (``BallTracker.step_stereo``), so
the robot session (``ttdrake simulate --plant hardware``) pairs with ``max_skew_s`` = one frame
period; one hardware trigger for both cameras is still the better setup.

Hardware trigger option (``trigger="hardware"``): wire one trigger line to both cameras' trigger
inputs (a function generator or a microcontroller at the frame rate; or the strobe output of the
left camera to the trigger input of the right, on PointGrey/FLIR cameras GPIO line 1/2 with
"TriggerMode=On, TriggerSource=Line0" set in the vendor tool or SDK, since generic OpenCV backends
do not expose trigger settings). Then the k-th frame of each camera belongs to the same exposure,
and the driver pairs frames by order, not by time, and stamps both with the left camera's time.

Calibration: :meth:`StereoCameraDriver.from_calibration` reads the perception issue's calibration
file (``ttdrake.estimation.camera_model.load_calibration``: JSON or YAML with, per camera,
width/height (px), fx/fy/cx/cy (px), OpenCV distortion, the pose ``R_TC``/``p_TC`` of camera C in
the table frame T (m) and ``rate_hz``) and checks that the frames have the calibrated resolution.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ttdrake.estimation.camera_model import StereoRig, load_calibration

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


@dataclass(frozen=True)
class TimedFrame:
    """One image: RGB, (height, width, 3) uint8, captured at ``t_capture`` (monotonic s)."""

    rgb: np.ndarray
    t_capture: float
    index: int  #: frame number in this source, from 0


@dataclass(frozen=True)
class StereoFrame:
    """A left/right pair. ``skew_s`` = right capture time minus left capture time (s)."""

    left: TimedFrame
    right: TimedFrame

    @property
    def skew_s(self) -> float:
        return self.right.t_capture - self.left.t_capture


class CaptureSource:
    """One camera: a device index, a video file or an image folder (see the module docstring)."""

    def __init__(
        self,
        spec: int | str | Path,
        fps: float | None = None,
        latency_s: float = 0.0,
        t_origin: float | None = None,
    ) -> None:
        self.spec = spec
        self.latency_s = float(latency_s)
        self.t_origin = time.monotonic() if t_origin is None else float(t_origin)
        self._index = 0
        self._files: list[Path] | None = None
        self._cap: cv2.VideoCapture | None = None
        self.live = isinstance(spec, int)
        if self.live:
            self._cap = cv2.VideoCapture(int(spec))
            if not self._cap.isOpened():
                raise OSError(f"camera device {spec} could not be opened")
            self.fps = fps or float(self._cap.get(cv2.CAP_PROP_FPS)) or None
            return
        path = Path(spec)
        if path.is_dir():
            self._files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            if not self._files:
                raise OSError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {path}")
            if fps is None or fps <= 0.0:
                raise ValueError(f"an image folder needs fps > 0 to time its frames ({path})")
            self.fps = float(fps)
            return
        if not path.exists():
            raise FileNotFoundError(f"no camera source {path}")
        self._cap = cv2.VideoCapture(str(path))
        if not self._cap.isOpened():
            raise OSError(f"video file {path} could not be opened")
        self.fps = fps or float(self._cap.get(cv2.CAP_PROP_FPS)) or None
        if self.fps is None:
            raise ValueError(f"{path} has no frame rate; give fps")

    def grab(self) -> float | None:
        """Capture the next frame without decoding it; its capture time (monotonic s), or None
        at the end of a file / folder or on a device error."""
        if self._files is not None:
            if self._index >= len(self._files):
                return None
            return self.t_origin + self._index / self.fps
        assert self._cap is not None
        if not self._cap.grab():
            return None
        t_now = time.monotonic()
        if self.live:
            return t_now - self.latency_s
        msec = self._cap.get(cv2.CAP_PROP_POS_MSEC)
        t_file = msec / 1000.0 if msec > 0.0 or self._index == 0 else self._index / self.fps
        return self.t_origin + t_file

    def retrieve(self, t_capture: float) -> TimedFrame | None:
        """Decode the grabbed frame as RGB."""
        if self._files is not None:
            bgr = cv2.imread(str(self._files[self._index]), cv2.IMREAD_COLOR)
            if bgr is None:
                raise OSError(f"could not read image {self._files[self._index]}")
        else:
            assert self._cap is not None
            ok, bgr = self._cap.retrieve()
            if not ok:
                return None
        frame = TimedFrame(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), t_capture, self._index)
        self._index += 1
        return frame

    def read(self) -> TimedFrame | None:
        """The next frame with its capture time, or None at the end."""
        t = self.grab()
        return None if t is None else self.retrieve(t)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()


class StereoCameraDriver:
    """Two :class:`CaptureSource` s paired into :class:`StereoFrame` s."""

    def __init__(
        self,
        left: CaptureSource,
        right: CaptureSource,
        max_skew_s: float = 0.002,
        trigger: str = "software",
        rig: StereoRig | None = None,
        max_drops: int = 10,
    ) -> None:
        if trigger not in ("software", "hardware"):
            raise ValueError(f"trigger must be 'software' or 'hardware', got {trigger!r}")
        self.left = left
        self.right = right
        self.max_skew_s = float(max_skew_s)
        self.trigger = trigger
        self.rig = rig
        self.max_drops = int(max_drops)
        self.dropped = 0  #: frames dropped because they had no partner within max_skew_s
        self.pairs = 0  #: pairs delivered

    @classmethod
    def from_calibration(
        cls,
        calibration: str | Path,
        left_spec: int | str | Path,
        right_spec: int | str | Path,
        latency_s: float = 0.0,
        **kwargs: object,
    ) -> StereoCameraDriver:
        """Open both sources with the frame rate and resolution of a calibration file."""
        rig = load_calibration(calibration)
        t_origin = time.monotonic()
        left = CaptureSource(left_spec, rig.left.rate_hz, latency_s, t_origin)
        right = CaptureSource(right_spec, rig.right.rate_hz, latency_s, t_origin)
        return cls(left, right, rig=rig, **kwargs)

    @property
    def size(self) -> tuple[int, int] | None:
        """(width, height) in pixels from the calibration, if any."""
        if self.rig is None:
            return None
        return self.rig.left.width, self.rig.left.height

    def _check(self, frame: StereoFrame) -> StereoFrame:
        if self.rig is not None:
            for cam, f in ((self.rig.left, frame.left), (self.rig.right, frame.right)):
                h, w = f.rgb.shape[:2]
                if (w, h) != (cam.width, cam.height):
                    raise ValueError(
                        f"{cam.name}: frame is {w}x{h} px, calibration is {cam.width}x{cam.height}"
                    )
        self.pairs += 1
        return frame

    def read_pair(self) -> StereoFrame | None:
        """The next left/right pair, or None when a source has ended or no pair was found
        within ``max_drops`` dropped frames."""
        t_l, t_r = self.left.grab(), self.right.grab()  # back to back: smallest skew
        if t_l is None or t_r is None:
            return None
        fl, fr = self.left.retrieve(t_l), self.right.retrieve(t_r)
        if fl is None or fr is None:
            return None
        if self.trigger == "hardware":
            fr = TimedFrame(fr.rgb, fl.t_capture, fr.index)
            return self._check(StereoFrame(fl, fr))
        for _ in range(self.max_drops + 1):
            if abs(fr.t_capture - fl.t_capture) <= self.max_skew_s:
                return self._check(StereoFrame(fl, fr))
            self.dropped += 1
            if fl.t_capture < fr.t_capture:
                fl = self.left.read()
            else:
                fr = self.right.read()
            if fl is None or fr is None:
                return None
        return None

    def close(self) -> None:
        self.left.close()
        self.right.close()
