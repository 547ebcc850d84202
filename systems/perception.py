"""Perception LeafSystems: detection, triangulation, estimation and hit prediction.

Thin wrappers around ``ttdrake.estimation``. Only :class:`BallEstimatorSystem` has state (the
tracker, as abstract state, updated periodically at the camera rate); detection and
triangulation are functions of their inputs, evaluated when the estimator updates. Outputs of
the estimator depend on its state (and time) only, so the detector's region-of-interest input
can be wired from the estimator without an algebraic loop.

Ports:

- ``BallDetectorSystem``: in ``camera_left.rgb_image``, ``camera_right.rgb_image``
  (ImageRgba8U; a 0 x 0 image is a dropped frame), ``rois`` (from the estimator);
  out ``detections`` (tuple of two lists of ``Detection``).
- ``TriangulatorSystem``: in ``detections``; out ``ball_points`` (list of ``BallPoint``). Its
  pixel noise and reprojection gate come from the detector's measured error and the rig's
  calibration RMS (``TriangulationConfig.for_rig``) unless a config is given.
- ``BallEstimatorSystem``: in ``ball_points``, optional ``capture_time`` (vector 1: the
  mid-exposure time of the frame pair, s on the diagram clock), or, for cameras paired in
  software, optional ``capture_times`` (vector 2: each camera's) with ``detections`` (the
  detector's pair of lists) instead of ``ball_points``; out ``ball_estimate``
  (``BallEstimate``), ``ball_state`` (vector [valid, t, p_TB(3), v_TB(3), w_B(3)], finite),
  ``rois``.
- ``HitPredictorSystem``: in ``ball_estimate``; out ``hit_prediction`` (``HitPrediction``)
  and ``hit_state`` (vector of 18, see ``HitPrediction.as_vector``). The prediction (compiled,
  about 0.1 ms) is computed once per new estimate and shared by both outputs.

Measurement time. Each stereo measurement is stamped with the time the ball was where the
frame shows it (mid-exposure), on the diagram clock, not with the time the estimator reads the
frame: the ``capture_time`` input where it is connected (the hardware plant's
``stereo.capture_time``), else the update time minus the constant ``camera_latency_s``
(simulated cameras render mid-exposure at the context time: 0, the default). With
``capture_times`` wired, each camera's time is its own: free-running cameras paired in software
expose up to a frame apart (a frame at 150 fps is 33 mm of a 5 m/s ball), and the tracker moves
the earlier camera's detections to the later camera's time before it triangulates them
(``BallTracker.step_stereo``, ``ttdrake.estimation.stereo_sync``); the frame's time is the later
one. With a capture time wired, a frame whose time is not finite (no frame yet) or not newer
than the last one processed (the camera held its previous pair) is skipped rather than fed to
the tracker twice. The estimate's ``t``, and so the hit prediction's ``t_hit``, are then on the
diagram clock and free of the camera latency; ``ttdrake.hardware.latency`` says how the latency
is made up.
"""

from __future__ import annotations

import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import DiagramBuilder, LeafSystem, OutputPort
from pydrake.systems.sensors import ImageRgba8U

from ttdrake.estimation.camera_model import StereoRig
from ttdrake.estimation.detection import DetectorConfig, detect
from ttdrake.estimation.hit_prediction import HitPrediction, predict_hit
from ttdrake.estimation.kernels import warm_up
from ttdrake.estimation.tracker import BallEstimate, BallTracker, TrackerConfig
from ttdrake.estimation.triangulation import TriangulationConfig, triangulate
from ttdrake.physics.bounce import REALISTIC, BounceModel
from ttdrake.physics.flight import FlightParams
from ttdrake.physics.table import BALL_RADIUS


def _rgb(image: ImageRgba8U) -> np.ndarray | None:
    """The image's RGBA pixels as a view (the detector reads RGB or RGBA: no full-image copy)."""
    if image.width() == 0 or image.height() == 0:
        return None
    return image.data


#: m, the closest a ball comes to a ceiling camera (they hang 2.6 m above the table; a lob
#: rarely tops 1.5 m): sets the largest blob that can be a ball (``ball_detector_config``)
NEAREST_BALL_M = 1.0


def ball_detector_config(rig: StereoRig, nearest_m: float = NEAREST_BALL_M) -> DetectorConfig:
    """The detector's thresholds with the largest blob area set from the rig: twice the area of
    a ball ``nearest_m`` from the camera with the longest focal length (a margin for motion
    blur). Larger orange blobs, such as the links of an orange KUKA arm, are not a ball."""
    f = max(max(cam.fx, cam.fy) for cam in rig.cameras)
    area = 2.0 * np.pi * (f * BALL_RADIUS / nearest_m) ** 2
    return DetectorConfig(max_area_px=float(area))


class BallDetectorSystem(LeafSystem):
    def __init__(self, rig: StereoRig, cfg: DetectorConfig | None = None, meter=None) -> None:
        super().__init__()
        self._cfg = cfg or ball_detector_config(rig)
        self._meter = meter
        self._names = [cam.name for cam in rig.cameras]
        for name in self._names:
            self.DeclareAbstractInputPort(f"{name}.rgb_image", AbstractValue.Make(ImageRgba8U()))
        self.DeclareAbstractInputPort("rois", AbstractValue.Make(None))
        self.DeclareAbstractOutputPort(
            "detections", lambda: AbstractValue.Make(([], [])), self._calc
        )

    def _calc(self, context, output) -> None:
        t0 = time.thread_time()
        rois_port = self.GetInputPort("rois")
        rois = rois_port.Eval(context) if rois_port.HasValue(context) else None
        dets = []
        for i, name in enumerate(self._names):
            img = _rgb(self.GetInputPort(f"{name}.rgb_image").Eval(context))
            dets.append(detect(img, self._cfg, None if rois is None else [rois[i]]))
        output.set_value((dets[0], dets[1]))
        if self._meter is not None:
            self._meter.add("detector", context.get_time(), time.thread_time() - t0)


class TriangulatorSystem(LeafSystem):
    def __init__(self, rig: StereoRig, cfg: TriangulationConfig | None = None, meter=None) -> None:
        super().__init__()
        self._rig, self._cfg = rig, cfg or TriangulationConfig.for_rig(rig)
        self._meter = meter
        self.DeclareAbstractInputPort("detections", AbstractValue.Make(([], [])))
        self.DeclareAbstractOutputPort("ball_points", lambda: AbstractValue.Make([]), self._calc)

    @property
    def config(self) -> TriangulationConfig:
        return self._cfg

    def _calc(self, context, output) -> None:
        t0 = time.thread_time()
        left, right = self.get_input_port(0).Eval(context)
        output.set_value(triangulate(self._rig, left, right, self._cfg))
        if self._meter is not None:
            self._meter.add("triangulator", context.get_time(), time.thread_time() - t0)


class BallEstimatorSystem(LeafSystem):
    """The tracker (EKF + spin fit) as abstract state, updated every camera frame.

    ``camera_latency_s`` (s, >= 0): how long before the update the frames it reads were
    exposed (mid-exposure), used when ``capture_time`` is not connected."""

    def __init__(
        self,
        rig: StereoRig,
        params: FlightParams | None = None,
        bounce: BounceModel = REALISTIC,
        cfg: TrackerConfig | None = None,
        offset_s: float = 0.0,
        camera_latency_s: float = 0.0,
        meter=None,
        triangulation: TriangulationConfig | None = None,
    ) -> None:
        """``triangulation``: the pixel noise and gates the tracker triangulates with when it
        pairs skewed frames itself (``capture_times`` wired; default
        ``TriangulationConfig.for_rig(rig)``, as the triangulator system's)."""
        super().__init__()
        if not (np.isfinite(camera_latency_s) and camera_latency_s >= 0.0):
            raise ValueError(f"camera_latency_s must be finite and >= 0 s, got {camera_latency_s}")
        warm_up()  # compile the kernels now, not at the first camera frame
        self._meter = meter
        self._rig = rig
        self._tri = triangulation or TriangulationConfig.for_rig(rig)
        self._latency = float(camera_latency_s)
        self._state = self.DeclareAbstractState(
            AbstractValue.Make(BallTracker(params, bounce, cfg, rate_hz=rig.left.rate_hz))
        )
        self._last_capture = self.DeclareDiscreteState(np.array([-np.inf]))
        self.DeclareAbstractInputPort("ball_points", AbstractValue.Make([]))
        self._capture_time = self.DeclareVectorInputPort("capture_time", 1)
        self._detections = self.DeclareAbstractInputPort("detections", AbstractValue.Make(([], [])))
        self._capture_times = self.DeclareVectorInputPort("capture_times", 2)
        period = 1.0 / rig.left.rate_hz
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, offset_s, self._update)
        state_only = {self.abstract_state_ticket(self._state)}
        self.DeclareAbstractOutputPort(
            "ball_estimate",
            lambda: AbstractValue.Make(BallEstimate()),
            self._calc_estimate,
            prerequisites_of_calc=state_only,
        )
        self.DeclareVectorOutputPort(
            "ball_state", 11, self._calc_state, prerequisites_of_calc=state_only
        )
        self.DeclareAbstractOutputPort(
            "rois",
            lambda: AbstractValue.Make(None),
            self._calc_rois,
            prerequisites_of_calc=state_only
            | {self.time_ticket(), self._capture_time.ticket(), self._capture_times.ticket()},
        )

    @property
    def camera_latency_s(self) -> float:
        return self._latency

    def frame_time(self, context) -> float:
        """Mid-exposure time (s, diagram clock) of the frame the inputs hold now: the
        ``capture_time`` input if connected, else the context time minus the camera latency.
        With ``capture_times`` connected: the later camera's time. NaN or -inf when the
        connected capture time says there is no frame yet."""
        if self._capture_times.HasValue(context):
            return float(np.max(self._capture_times.Eval(context)))
        if self._capture_time.HasValue(context):
            return float(self._capture_time.Eval(context)[0])
        return context.get_time() - self._latency

    def _update(self, context, state) -> None:
        t0 = time.thread_time()
        self._step(context, state)
        if self._meter is not None:
            # the tracker's own work; the detector and triangulator it pulls add theirs
            self._meter.add("estimator", context.get_time(), time.thread_time() - t0)

    def _step(self, context, state) -> None:
        t_frame = self.frame_time(context)
        stamped = self._capture_time.HasValue(context) or self._capture_times.HasValue(context)
        if stamped:
            last = context.get_discrete_state(self._last_capture).get_value()[0]
            if not np.isfinite(t_frame) or t_frame <= last:
                return  # no frame yet, or the same pair again: nothing new to measure
            state.get_mutable_discrete_state(self._last_capture).set_value([t_frame])
        # ``state`` is Drake's copy of this system's state for the update: step it in place.
        tracker = state.get_mutable_abstract_state(self._state).get_value()
        if self._capture_times.HasValue(context):
            t_left, t_right = (float(t) for t in self._capture_times.Eval(context))
            left, right = self._detections.Eval(context)
            tracker.step_stereo(self._rig, t_left, left, t_right, right, self._tri)
            return
        tracker.step(t_frame, self.get_input_port(0).Eval(context))

    def _tracker(self, context) -> BallTracker:
        return context.get_abstract_state(self._state).get_value()

    def _calc_estimate(self, context, output) -> None:
        output.set_value(self._tracker(context).estimate())

    def _calc_state(self, context, output) -> None:
        e = self._tracker(context).estimate()
        vec = np.concatenate([[float(e.valid), e.t], e.p_TB, e.v_TB, e.w_B])
        output.SetFromVector(np.nan_to_num(vec))

    def _calc_rois(self, context, output) -> None:
        # the window for the frame being detected: predicted to its exposure, not to now
        t_frame = self.frame_time(context)
        if not np.isfinite(t_frame):
            t_frame = context.get_time() - self._latency
        output.set_value(self._tracker(context).predicted_rois(self._rig, t_frame))


class HitPredictorSystem(LeafSystem):
    def __init__(
        self, params: FlightParams | None = None, bounce: BounceModel = REALISTIC, meter=None
    ) -> None:
        super().__init__()
        self._meter = meter
        self._params, self._bounce = params or FlightParams(), bounce
        self._last: tuple | None = None  # (estimate key, prediction): a cache, not state
        warm_up()
        self.DeclareAbstractInputPort("ball_estimate", AbstractValue.Make(BallEstimate()))
        self.DeclareAbstractOutputPort(
            "hit_prediction", lambda: AbstractValue.Make(HitPrediction()), self._calc_prediction
        )
        self.DeclareVectorOutputPort("hit_state", 18, self._calc_vector)

    def _predict(self, context) -> HitPrediction:
        """The prediction from the current estimate, computed once per estimate: both outputs,
        and every evaluation between two camera frames, reuse it."""
        e: BallEstimate = self.get_input_port(0).Eval(context)
        if not e.valid:
            return HitPrediction(t_made=e.t)
        key = (e.t, e.p_TB.tobytes(), e.v_TB.tobytes(), e.w_B.tobytes(), e.P.tobytes())
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        t0 = time.thread_time()
        hp = predict_hit(e.t, np.r_[e.p_TB, e.v_TB], e.P, e.w_B, self._params, self._bounce)
        self._last = (key, hp)
        if self._meter is not None:
            self._meter.add("hit_predictor", context.get_time(), time.thread_time() - t0)
        return hp

    def _calc_prediction(self, context, output) -> None:
        output.set_value(self._predict(context))

    def _calc_vector(self, context, output) -> None:
        output.SetFromVector(self._predict(context).as_vector())


def add_perception(
    builder: DiagramBuilder,
    rig: StereoRig,
    image_ports: dict[str, object] | None,
    params: FlightParams | None = None,
    bounce: BounceModel = REALISTIC,
    offset_s: float = 0.0,
    camera_latency_s: float = 0.0,
    capture_time_port: OutputPort | None = None,
    detections_port: OutputPort | None = None,
    meter=None,
    triangulation: TriangulationConfig | None = None,
    capture_times_port: OutputPort | None = None,
) -> dict[str, LeafSystem]:
    """Wire detector -> triangulator -> estimator -> hit predictor to the given image output
    ports (keyed ``camera_left.rgb_image`` / ``camera_right.rgb_image``), or, with
    ``detections_port`` (the simulated plant's fast ``stereo.detections``) instead of images,
    triangulator -> estimator -> hit predictor (no detector).

    ``capture_time_port`` (the hardware plant's ``stereo.capture_time``, diagram clock) stamps
    each measurement with its frame's mid-exposure time; without it the estimator uses its
    update time minus ``camera_latency_s`` (s). ``capture_times_port`` (the hardware plant's
    ``stereo.capture_times``) instead: each camera's time, the estimator pairing the detections
    itself across the skew (the triangulator system is then not on the estimator's path).
    ``meter`` (a ``CpuMeter``) records each system's thread CPU time. ``triangulation``: the
    triangulator's pixel noise and gates (default: ``TriangulationConfig.for_rig(rig)``, the
    measured detector error with the rig's calibration RMS)."""
    if (image_ports is None) == (detections_port is None):
        raise ValueError("add_perception needs image ports or a detections port (one of them)")
    systems: dict[str, LeafSystem] = {}
    if capture_time_port is not None and capture_times_port is not None:
        raise ValueError("add_perception takes capture_time_port or capture_times_port, not both")
    tri = builder.AddSystem(TriangulatorSystem(rig, triangulation, meter=meter))
    tri.set_name("triangulator")
    est = builder.AddSystem(
        BallEstimatorSystem(
            rig,
            params,
            bounce,
            offset_s=offset_s,
            camera_latency_s=camera_latency_s,
            meter=meter,
            triangulation=tri.config,
        )
    )
    est.set_name("ball_estimator")
    hit = builder.AddSystem(HitPredictorSystem(params, bounce, meter=meter))
    hit.set_name("hit_predictor")
    if image_ports is not None:
        det = builder.AddSystem(BallDetectorSystem(rig, meter=meter))
        det.set_name("ball_detector")
        for name, port in image_ports.items():
            builder.Connect(port, det.GetInputPort(name))
        builder.Connect(est.GetOutputPort("rois"), det.GetInputPort("rois"))
        detections_port = det.GetOutputPort("detections")
        systems["detector"] = det
    builder.Connect(detections_port, tri.GetInputPort("detections"))
    if capture_times_port is not None:
        builder.Connect(detections_port, est.GetInputPort("detections"))
        builder.Connect(capture_times_port, est.GetInputPort("capture_times"))
    builder.Connect(tri.GetOutputPort("ball_points"), est.GetInputPort("ball_points"))
    builder.Connect(est.GetOutputPort("ball_estimate"), hit.GetInputPort("ball_estimate"))
    if capture_time_port is not None:
        builder.Connect(capture_time_port, est.GetInputPort("capture_time"))
    systems.update({"triangulator": tri, "estimator": est, "hit_predictor": hit})
    return systems
