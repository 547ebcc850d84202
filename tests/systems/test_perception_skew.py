"""Cameras paired in software expose up to a frame apart. With each camera's capture time wired
(the hardware plant's ``stereo.capture_times``), the diagram's estimator pairs the frames across
the skew exactly as the library's ``BallTracker.step_stereo`` does (the same estimates, bit for
bit), where stamping the pair with its mean time (``stereo.capture_time``) triangulates two
different instants as one and loses or biases the track. Detections are projections of a
ground-truth flight plus seeded pixel noise; the right camera exposes a frame before the left."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from ttdrake.estimation.camera_model import default_stereo_rig
from ttdrake.estimation.detection import Detection
from ttdrake.estimation.hit_prediction import predict_hit
from ttdrake.estimation.tracker import BallTracker
from ttdrake.estimation.triangulation import TriangulationConfig
from ttdrake.scenarios.incoming import sample_incoming
from ttdrake.systems.perception import add_perception

FPS = 150.0
PERIOD = 1.0 / FPS
RIG = default_stereo_rig(640, 512, rate_hz=FPS)
PIXEL_SIGMA = 0.2  # px per axis
TRI = TriangulationConfig(pixel_sigma=PIXEL_SIGMA, max_reprojection_px=5.0 * PIXEL_SIGMA)
LAG_FRAMES = 1.0  # the right camera exposes this many periods before the left
READ_DELAY_S = 0.002  # the left frame read this long after its exposure


def frame(traj, noise, k: int):
    """Frame k: (t_left, left detections, t_right, right detections)."""
    t_a = k * PERIOD - READ_DELAY_S
    t_b = t_a - LAG_FRAMES * PERIOD
    if t_b < 0.0:
        return t_a, [], t_b, []
    dets = []
    for cam, t, nz in ((RIG.left, t_a, noise[0, k]), (RIG.right, t_b, noise[1, k])):
        u, v = cam.project(traj.state(t)[0]) + nz
        dets.append([Detection(u, v, 40.0, 3.5)])
    return t_a, dets[0], t_b, dets[1]


class SkewedCameras(LeafSystem):
    """The frame pair read at the context time, with each camera's and the mean capture time."""

    def __init__(self, traj, noise) -> None:
        super().__init__()
        self._traj, self._noise = traj, noise

        def pair(c):
            return frame(self._traj, self._noise, int(round(c.get_time() / PERIOD)))

        t = {self.time_ticket()}
        self.DeclareAbstractOutputPort(
            "stereo.detections",
            lambda: AbstractValue.Make(([], [])),
            lambda c, out: out.set_value((pair(c)[1], pair(c)[3])),
            prerequisites_of_calc=t,
        )
        self.DeclareVectorOutputPort(
            "stereo.capture_times",
            2,
            lambda c, out: out.SetFromVector([pair(c)[0], pair(c)[2]]),
            prerequisites_of_calc=t,
        )
        self.DeclareVectorOutputPort(
            "stereo.capture_time",
            1,
            lambda c, out: out.SetFromVector([0.5 * (pair(c)[0] + pair(c)[2])]),
            prerequisites_of_calc=t,
        )


def run_diagram(traj, noise, each: bool, t_end: float):
    builder = DiagramBuilder()
    cams = builder.AddSystem(SkewedCameras(traj, noise))
    timing = (
        {"capture_times_port": cams.GetOutputPort("stereo.capture_times")}
        if each
        else {"capture_time_port": cams.GetOutputPort("stereo.capture_time")}
    )
    systems = add_perception(
        builder,
        RIG,
        None,
        params=traj.params,
        detections_port=cams.GetOutputPort("stereo.detections"),
        triangulation=TRI,
        **timing,
    )
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.Initialize()
    est = systems["estimator"]
    valid = 0
    for k in range(1, int(t_end / PERIOD) + 1):
        sim.AdvanceTo(k * PERIOD + 1e-6)
        e = est._tracker(est.GetMyContextFromRoot(sim.get_context())).estimate()
        valid += e.valid
    return est._tracker(est.GetMyContextFromRoot(sim.get_context())).estimate(), valid


@pytest.fixture(scope="module")
def flight():
    rng = np.random.default_rng(7)
    traj = sample_incoming(rng)
    noise = rng.normal(0.0, PIXEL_SIGMA, (2, 400, 2))
    return traj, noise


def test_the_diagram_pairs_skewed_frames_as_the_tracker_does(flight):
    traj, noise = flight
    t_end = traj.t_hit - 0.1
    est, valid = run_diagram(traj, noise, each=True, t_end=t_end)
    ref = BallTracker(params=traj.params, rate_hz=FPS)
    for k in range(int(t_end / PERIOD) + 1):
        t_a, left, t_b, right = frame(traj, noise, k)
        ref.step_stereo(RIG, t_a, left, t_b, right, TRI)
    want = ref.estimate()
    assert est.valid and want.valid and est.t == want.t
    np.testing.assert_array_equal(est.p_TB, want.p_TB)
    np.testing.assert_array_equal(est.P, want.P)
    # and it is the right answer: the hit state within millimetres of the truth
    hp = predict_hit(est.t, np.r_[est.p_TB, est.v_TB], est.P, est.w_B, traj.params)
    p_true, v_true, _ = traj.hit_state()
    assert hp.valid and np.linalg.norm(hp.p_TB - p_true) < 0.01
    # the mean-time stamp, the wiring without each camera's time, does much worse
    naive, naive_valid = run_diagram(traj, noise, each=False, t_end=t_end)
    err = np.inf
    if naive.valid:
        hn = predict_hit(naive.t, np.r_[naive.p_TB, naive.v_TB], naive.P, naive.w_B, traj.params)
        err = np.linalg.norm(hn.p_TB - p_true) if hn.valid else np.inf
    assert naive_valid < 0.5 * valid or err > 3.0 * np.linalg.norm(hp.p_TB - p_true) + 0.005
