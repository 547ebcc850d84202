"""Fast simulated stereo cameras: the true ball projected into each camera, as the detector
would report it, without rendering.

For long closed-loop runs and benchmarks, where rendering two images per frame (about 25 ms
each here) would dominate. Each frame, at the camera rate, each camera of the rig reports the
ball centre's projection (with the rig's lens distortion, ``CameraModel.project``) plus the
detector's measured pixel error, or nothing when

- the ball is behind the camera or outside the image,
- the ball is below the floor (``BallFlight.park``: out of play),
- the frame is dropped (probability ``drop_probability``, per camera and frame), which stands
  for everything that loses a real detection: motion blur, a dropped camera frame, glare.

Defaults from ``benchmarks/results/perception.json`` (the rendered-image detector at 640 x 512
px, sensor noise, 2 ms exposure, distractors): ``detection_error_px_rms`` 0.45 px (the 2-D RMS,
so 0.45 / sqrt 2 per axis) and ``dropped_camera_frame_fraction`` 0.05. Not modelled here: the
arm occluding the ball and distractors (the rendered cameras of the simulated plant have both).

Latency. A frame is exposed at its frame time t_k = k / rate (mid-exposure) and delivered
``latency_s`` later (``LatencyConfig.camera_latency_s``). The system keeps the frames of the
last few periods in its state; the outputs show the newest delivered frame:
``stereo.detections`` (tuple of the left and right ``Detection`` lists, the triangulator's input)
and ``stereo.capture_time`` (its frame time, s, -inf before the first). Like the hardware
plant's camera system, the frame captured at a tick is output from that tick on, so a
perception update at the same tick reads the frame before it: stamped with its capture time,
the measurement is exact, one camera period older.

The random draws of a frame come from ``numpy.random.default_rng((seed, camera, frame))``:
reproducible, and no generator state outside the context.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, LeafSystem, State

from ttdrake.estimation.camera_model import StereoRig
from ttdrake.estimation.detection import Detection
from ttdrake.physics.table import BALL_RADIUS, TABLE_HEIGHT


@dataclass(frozen=True)
class FastCameraConfig:
    """What the fast cameras report (px, s)."""

    #: 2-D RMS error of a detection (px): perception.json's detection_error_px_rms at 640 x 512
    pixel_error_rms_px: float = 0.45
    #: probability that a camera reports nothing in a frame: perception.json's dropped fraction
    drop_probability: float = 0.05
    latency_s: float = 0.0  #: mid-exposure to delivery (s), LatencyConfig.camera_latency_s

    def __post_init__(self) -> None:
        if not (math.isfinite(self.pixel_error_rms_px) and self.pixel_error_rms_px >= 0.0):
            raise ValueError(f"pixel_error_rms_px must be >= 0 px, got {self.pixel_error_rms_px}")
        if not 0.0 <= self.drop_probability < 1.0:
            raise ValueError(f"drop_probability must be in [0, 1), got {self.drop_probability}")
        if not (math.isfinite(self.latency_s) and self.latency_s >= 0.0):
            raise ValueError(f"latency_s must be finite and >= 0 s, got {self.latency_s}")


def project_detections(
    rig: StereoRig, p_TB: np.ndarray, config: FastCameraConfig, seed: int, frame: int
) -> tuple[list[Detection], list[Detection]]:
    """The detections of one frame for a ball centre at ``p_TB`` (m, frame T)."""
    out: list[list[Detection]] = [[], []]
    if not np.all(np.isfinite(p_TB)) or p_TB[2] < -TABLE_HEIGHT:
        return out[0], out[1]
    sigma = config.pixel_error_rms_px / math.sqrt(2.0)
    for i, cam in enumerate(rig.cameras):
        rng = np.random.default_rng((seed, i, frame))
        if rng.random() < config.drop_probability:
            continue
        z = cam.to_camera(p_TB)[2]
        if z <= 0.05:
            continue
        uv = cam.project(p_TB) + rng.normal(0.0, sigma, 2)
        if not cam.in_image(uv[None])[0]:
            continue
        radius = cam.fx * BALL_RADIUS / z
        out[i].append(Detection(float(uv[0]), float(uv[1]), math.pi * radius**2, radius))
    return out[0], out[1]


class FastStereoCameras(LeafSystem):
    """See the module docstring. Input ``ball.state_truth`` (9); outputs ``stereo.detections``
    and ``stereo.capture_time``."""

    def __init__(self, rig: StereoRig, config: FastCameraConfig | None = None, seed: int = 0):
        super().__init__()
        self._rig = rig
        self._config = config or FastCameraConfig()
        self._seed = int(seed)
        self._rate = float(rig.left.rate_hz)
        if abs(rig.right.rate_hz - self._rate) > 1e-9:
            raise ValueError("both cameras of the rig must run at the same rate")
        period = 1.0 / self._rate
        # Frames captured but possibly not yet delivered: enough for the latency, plus one.
        self._keep = int(math.ceil(self._config.latency_s / period)) + 2
        self._ball = self.DeclareVectorInputPort("ball.state_truth", 9)
        self._frames = self.DeclareAbstractState(AbstractValue.Make(()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._capture)
        state = {self.all_state_ticket(), self.time_ticket()}
        self.DeclareAbstractOutputPort(
            "stereo.detections",
            lambda: AbstractValue.Make(([], [])),
            lambda c, out: out.set_value(self._delivered(c)[1]),
            prerequisites_of_calc=state,
        )
        self.DeclareVectorOutputPort(
            "stereo.capture_time",
            1,
            lambda c, out: out.SetFromVector([self._delivered(c)[0]]),
            prerequisites_of_calc=state,
        )

    @property
    def config(self) -> FastCameraConfig:
        return self._config

    def _capture(self, context: Context, state: State) -> None:
        t = context.get_time()
        frame = int(round(t * self._rate))
        dets = project_detections(
            self._rig, np.asarray(self._ball.Eval(context))[:3], self._config, self._seed, frame
        )
        frames = context.get_abstract_state(self._frames).get_value()
        frames = (*frames, (frame / self._rate, dets))[-self._keep :]
        state.get_mutable_abstract_state(self._frames).set_value(frames)

    def _delivered(self, context: Context) -> tuple[float, tuple]:
        t = context.get_time()
        frames = context.get_abstract_state(self._frames).get_value()
        for t_capture, dets in reversed(frames):
            if t_capture + self._config.latency_s <= t + 1e-9:
                return t_capture, dets
        return -math.inf, ([], [])


__all__ = ["FastCameraConfig", "FastStereoCameras", "project_detections"]
