"""Latency compensation in the diagram, with numbers.

Estimate: a ground-truth ball seen by a stereo camera that delivers each frame ``L`` late (its
detections show the ball at t - L when the estimator reads them at t). Uncompensated, the hit
comes out about L late and the estimate about speed x L behind the ball; stamped with the
capture time (a port, or the known constant latency) the bias is within the estimator's noise.

Plan: the StrokePlannerSystem's commands run through a model of the RSI controller that is at a
command one cycle (or three) after it samples it. With the command latency compensated the racket
is at the planned hit position at the hit time within 1 mm; without, it misses by about the
racket speed times the latency.
"""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from ttdrake.estimation.camera_model import default_stereo_rig
from ttdrake.estimation.detection import Detection
from ttdrake.estimation.triangulation import TriangulationConfig
from ttdrake.hardware.latency import LatencyConfig
from ttdrake.kinematics.planner import (
    CONTROL_PERIOD,
    StrokePlanner,
    StrokeRequest,
    limit_violations,
    racket_target,
)
from ttdrake.kinematics.robot import Q_READY, QDD_MAX, build_robot_model
from ttdrake.scenarios.incoming import BallTrajectory, sample_incoming
from ttdrake.systems.perception import BallEstimatorSystem, HitPredictorSystem, TriangulatorSystem
from ttdrake.systems.stroke_planner import StrokePlannerSystem

RIG = default_stereo_rig(640, 512)
RATE = RIG.left.rate_hz  # Hz
#: 2 ms shutter, 7 ms readout and transfer: the frame's grab is 8 ms after mid-exposure
CAMERA = LatencyConfig(camera_exposure_s=0.002, camera_transfer_s=0.007)
SIGMA_PX = 0.4
#: the triangulator configured for this camera's pixel noise (not the measured detector's)
TRIANGULATION = TriangulationConfig(pixel_sigma=SIGMA_PX)
TRIALS = 6


class DelayedStereoCamera(LeafSystem):
    """Detections (and the capture time) of a camera pair whose frames arrive ``latency_s`` late:
    read at context time t, they show the ball at t - latency_s, with seeded pixel noise."""

    def __init__(self, traj: BallTrajectory, latency_s: float, seed: int) -> None:
        super().__init__()
        self._traj, self._latency, self._seed = traj, latency_s, seed
        self.DeclareAbstractOutputPort(
            "detections",
            lambda: AbstractValue.Make(([], [])),
            self._calc_detections,
            prerequisites_of_calc={self.time_ticket()},
        )
        self.DeclareVectorOutputPort(
            "capture_time",
            1,
            lambda context, out: out.SetFromVector([context.get_time() - self._latency]),
            prerequisites_of_calc={self.time_ticket()},
        )

    def _calc_detections(self, context, output) -> None:
        t = context.get_time() - self._latency
        dets = ([], [])
        if self._traj.t[0] <= t <= self._traj.t[-1]:
            frame = int(round(context.get_time() * RATE))
            rng = np.random.default_rng([self._seed, frame])
            p, _, _ = self._traj.state(t)
            for cam, d in zip(RIG.cameras, dets, strict=True):
                uv = cam.project(p) + rng.normal(0.0, SIGMA_PX, 2)
                if cam.in_image(uv[None])[0]:
                    d.append(Detection(uv[0], uv[1], 40.0, 3.5))
        output.set_value(dets)


def _predict(traj: BallTrajectory, seed: int, mode: str) -> dict[str, float]:
    """Run camera -> triangulator -> estimator -> hit predictor up to 0.1 s before the hit.
    mode: "none" (no compensation), "constant" (known latency), "port" (capture times)."""
    latency = CAMERA.camera_latency_s
    builder = DiagramBuilder()
    cam = builder.AddSystem(DelayedStereoCamera(traj, latency, seed))
    tri = builder.AddSystem(TriangulatorSystem(RIG, TRIANGULATION))
    est = builder.AddSystem(
        BallEstimatorSystem(
            RIG, traj.params, camera_latency_s=latency if mode == "constant" else 0.0
        )
    )
    hit = builder.AddSystem(HitPredictorSystem(traj.params))
    builder.Connect(cam.GetOutputPort("detections"), tri.GetInputPort("detections"))
    builder.Connect(tri.GetOutputPort("ball_points"), est.GetInputPort("ball_points"))
    builder.Connect(est.GetOutputPort("ball_estimate"), hit.GetInputPort("ball_estimate"))
    if mode == "port":
        builder.Connect(cam.GetOutputPort("capture_time"), est.GetInputPort("capture_time"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(traj.t_hit - 0.1)
    ctx = sim.get_context()
    e = est.GetOutputPort("ball_estimate").Eval(est.GetMyContextFromRoot(ctx))
    hp = hit.GetOutputPort("hit_prediction").Eval(hit.GetMyContextFromRoot(ctx))
    assert e.valid and hp.valid
    p_true, v_true, _ = traj.state(e.t)
    _, v_hit, _ = traj.hit_state()
    return {
        "t_bias": hp.t_hit - traj.t_hit,  # s
        "p_error": float(np.linalg.norm(e.p_TB - p_true)),  # m, estimate vs ball at its time
        "speed": float(np.linalg.norm(v_true)),  # m/s
        "vx_hit": float(abs(v_hit[0])),  # m/s
        "t_est": e.t,
        "t_now": ctx.get_time(),
    }


@pytest.fixture(scope="module")
def predictions() -> dict[str, list[dict[str, float]]]:
    rng = np.random.default_rng(11)
    trajs = [sample_incoming(rng) for _ in range(TRIALS)]
    return {
        mode: [_predict(traj, seed, mode) for seed, traj in enumerate(trajs)]
        for mode in ("none", "constant", "port")
    }


def test_uncompensated_camera_latency_biases_the_hit_by_latency_times_speed(predictions):
    latency = CAMERA.camera_latency_s
    runs = predictions["none"]
    t_bias = np.array([r["t_bias"] for r in runs])
    p_error = np.array([r["p_error"] for r in runs])
    expected = np.array([r["speed"] for r in runs]) * latency  # m, 1.3 to 2.4 cm here
    # the hit comes out one latency late, every time
    assert np.all(np.abs(t_bias - latency) < 0.3 * latency), t_bias
    # the estimate trails the ball by its speed times the latency
    np.testing.assert_allclose(p_error, expected, rtol=0.3)
    # a racket there at the predicted time misses the ball by |v_x| x the time bias
    miss = np.array([r["vx_hit"] for r in runs]) * t_bias
    assert np.all(miss > 0.01), miss  # m


@pytest.mark.parametrize("mode", ["constant", "port"])
def test_compensated_camera_latency_leaves_only_estimator_noise(predictions, mode):
    runs = predictions[mode]
    t_bias = np.array([r["t_bias"] for r in runs])
    p_error = np.array([r["p_error"] for r in runs])
    # the estimate's time is the capture time on the diagram clock, one latency before now
    # (to within one camera period: the last frame read)
    for r in runs:
        age = r["t_now"] - r["t_est"]
        assert CAMERA.camera_latency_s - 1e-9 <= age <= CAMERA.camera_latency_s + 1.0 / RATE
    # bias of the hit time: well under a tenth of the latency, and within noise
    assert abs(t_bias.mean()) < 3.0 * t_bias.std(ddof=1) / np.sqrt(TRIALS) + 2e-4, t_bias
    assert np.all(np.abs(t_bias) < 0.002), t_bias  # s
    assert np.median(p_error) < 0.005, p_error  # m: noise, not the 1.3 to 2.4 cm of the latency


def test_compensation_removes_exactly_the_latency(predictions):
    """Per trial, the compensated hit time is one latency earlier than the uncompensated one (the
    rest, about -0.5 ms here, is the estimator's own error 0.1 s before the hit); the port and
    the constant latency give the same numbers."""
    latency = CAMERA.camera_latency_s
    for none, a, b in zip(
        predictions["none"], predictions["constant"], predictions["port"], strict=True
    ):
        assert none["t_bias"] - a["t_bias"] == pytest.approx(latency, abs=0.1 * latency)
        assert a["t_bias"] == pytest.approx(b["t_bias"], abs=1e-9)
        assert a["p_error"] == pytest.approx(b["p_error"], abs=1e-9)


def test_estimator_skips_frames_without_a_new_capture_time():
    """A held frame (same capture time) or no frame yet (-inf) is not measured again."""
    traj = sample_incoming(np.random.default_rng(3))

    class HeldCamera(DelayedStereoCamera):
        """Delivers a new frame only every second camera period (the capture time says so)."""

        def __init__(self) -> None:
            super().__init__(traj, 0.0, 0)
            self._hold = 2.0 / RATE

        def _calc_detections(self, context, output) -> None:
            t_frame = self._t_frame(context.get_time())
            d = ([], [])
            if t_frame >= 0.0:
                p, _, _ = traj.state(t_frame)
                d = tuple([Detection(*c.project(p), 40.0, 3.5)] for c in RIG.cameras)
            output.set_value(d)

        def _t_frame(self, t: float) -> float:
            k = np.floor(t / self._hold + 1e-9) - 1.0
            return k * self._hold if k >= 0.0 else -np.inf

    builder = DiagramBuilder()
    cam = builder.AddSystem(HeldCamera())
    clock = builder.AddSystem(_CaptureTimeOf(cam))
    tri = builder.AddSystem(TriangulatorSystem(RIG, TRIANGULATION))
    est = builder.AddSystem(BallEstimatorSystem(RIG, traj.params))
    builder.Connect(cam.GetOutputPort("detections"), tri.GetInputPort("detections"))
    builder.Connect(tri.GetOutputPort("ball_points"), est.GetInputPort("ball_points"))
    builder.Connect(clock.get_output_port(), est.GetInputPort("capture_time"))
    sim = Simulator(builder.Build())
    sim.AdvanceTo(0.3)
    ctx = est.GetMyContextFromRoot(sim.get_context())
    e = est.GetOutputPort("ball_estimate").Eval(ctx)
    tracker = ctx.get_abstract_state(0).get_value()
    assert e.valid
    # every update read a frame, but only every second one was new: the EKF saw each once
    assert tracker.updates == pytest.approx(0.3 * RATE / 2.0 - 2, abs=2)
    p, _, _ = traj.state(e.t)
    assert np.linalg.norm(e.p_TB - p) < 0.003  # m: noise-free frames, no double updates


class _CaptureTimeOf(LeafSystem):
    def __init__(self, cam) -> None:
        super().__init__()
        self.DeclareVectorOutputPort(
            "capture_time",
            1,
            lambda context, out: out.SetFromVector([cam._t_frame(context.get_time())]),
            prerequisites_of_calc={self.time_ticket()},
        )


def test_estimator_rejects_a_negative_camera_latency():
    with pytest.raises(ValueError, match="camera_latency_s"):
        BallEstimatorSystem(RIG, camera_latency_s=-0.001)


# -- command latency ------------------------------------------------------------------------

REQUEST = StrokeRequest(
    np.array([-0.2, 0.1, 0.3]), np.array([-5.0, 0.3, 0.5]), np.array([0.1, 0.15, 1.2]), 1.0
)


class LateController(LeafSystem):
    """The RSI controller as the planner sees it: every cycle it samples the command; the axes
    are at a sampled command ``delay_cycles`` cycles later (one: the correction of cycle k is the
    set point of cycle k + 1; more: servo lag), interpolating linearly in between. The abstract
    state is the history of (time the axes are there, command)."""

    def __init__(self, delay_cycles: int, q0: np.ndarray) -> None:
        super().__init__()
        self._delay = delay_cycles * CONTROL_PERIOD
        self._cmd = self.DeclareVectorInputPort("arm.position_commanded", 6)
        self._history = self.DeclareAbstractState(
            AbstractValue.Make([(-np.inf, np.array(q0, float))])
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(CONTROL_PERIOD, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "arm.position_measured",
            6,
            lambda context, out: out.SetFromVector(self.axes(context, context.get_time())),
            prerequisites_of_calc={self.all_state_ticket(), self.time_ticket()},
        )

    def _update(self, context, state) -> None:
        history = list(context.get_abstract_state(self._history).get_value())
        history.append((context.get_time() + self._delay, np.array(self._cmd.Eval(context))))
        state.get_mutable_abstract_state(self._history).set_value(history)

    def history(self, context) -> tuple[np.ndarray, np.ndarray]:
        h = context.get_abstract_state(self._history).get_value()[1:]
        return np.array([t for t, _ in h]), np.array([q for _, q in h])

    def axes(self, context, t: float) -> np.ndarray:
        """The axis angles at time t (rad): linear between the commands' arrival times."""
        times, qs = self.history(context)
        if len(times) == 0:
            return context.get_abstract_state(self._history).get_value()[0][1]
        return np.array([np.interp(t, times, qs[:, j]) for j in range(6)])


class RequestSource(LeafSystem):
    """Stroke requests: ``first`` until ``t_switch`` (s), then ``second`` (a refined prediction)."""

    def __init__(self, first: StrokeRequest, second: StrokeRequest, t_switch: float) -> None:
        super().__init__()
        a, b = first.as_vector(), second.as_vector()
        self.DeclareVectorOutputPort(
            "stroke",
            10,
            lambda context, out: out.SetFromVector(a if context.get_time() < t_switch else b),
            prerequisites_of_calc={self.time_ticket()},
        )


@pytest.fixture(scope="module")
def robot():
    return build_robot_model()


@pytest.fixture(scope="module")
def stroke_planner(robot):
    return StrokePlanner(robot)


def _run_stroke(planner, delay_cycles, latency_s, second=None, t_switch=0.3):
    builder = DiagramBuilder()
    system = builder.AddSystem(StrokePlannerSystem(planner, command_latency_s=latency_s))
    arm = builder.AddSystem(LateController(delay_cycles, Q_READY))
    source = builder.AddSystem(RequestSource(REQUEST, second or REQUEST, t_switch))
    builder.Connect(source.get_output_port(), system.GetInputPort("stroke"))
    builder.Connect(
        system.GetOutputPort("arm.position_commanded"), arm.GetInputPort("arm.position_commanded")
    )
    builder.Connect(
        arm.GetOutputPort("arm.position_measured"), system.GetInputPort("arm.position_measured")
    )
    sim = Simulator(builder.Build())
    t_hit = (second or REQUEST).t_hit
    sim.AdvanceTo(t_hit + (delay_cycles + 2) * CONTROL_PERIOD)
    ctx = arm.GetMyContextFromRoot(sim.get_context())
    memory = system.memory(system.GetMyContextFromRoot(sim.get_context()))
    return arm.axes(ctx, t_hit), arm.history(ctx)[1], memory


def _racket_speed(robot, planner) -> float:
    """Speed of the racket origin at the hit (m/s), from the planned trajectory."""
    from ttdrake.kinematics.trajectory import JointState

    plan = planner.plan(REQUEST, JointState(Q_READY), 0.0)
    h = 1e-4
    p = [robot.X_TR(plan.trajectory.sample(plan.t_hit + s).q).translation() for s in (-h, h)]
    return float(np.linalg.norm(p[1] - p[0]) / (2 * h))


@pytest.mark.parametrize(
    "delay_cycles, latency",
    [
        (1, LatencyConfig(driver_command_delay_s=0.0)),  # next-cycle set point only: 4 ms
        (3, LatencyConfig(controller_lag_s=0.004)),  # driver delay, next cycle, servo lag: 12 ms
    ],
)
def test_command_latency_compensation_hits_the_planned_pose(
    robot, stroke_planner, delay_cycles, latency
):
    L = latency.command_latency_s
    assert L == pytest.approx(delay_cycles * CONTROL_PERIOD)
    p_target = racket_target(REQUEST).X_TR.translation()
    speed = _racket_speed(robot, stroke_planner)  # about 1.2 m/s, the requested racket speed

    q_hit, commands, memory = _run_stroke(stroke_planner, delay_cycles, L)
    assert memory.plans == 1 and memory.rejections == 0
    hit_error = np.linalg.norm(robot.X_TR(q_hit).translation() - p_target)
    assert hit_error < 1e-3, hit_error  # m
    assert limit_violations(commands, CONTROL_PERIOD) == 0

    q_late, _, _ = _run_stroke(stroke_planner, delay_cycles, 0.0)
    miss = np.linalg.norm(robot.X_TR(q_late).translation() - p_target)
    # uncompensated: the racket is where the plan had it L earlier
    assert miss == pytest.approx(speed * L, rel=0.25), (miss, speed * L)
    assert miss > 4.0 * hit_error


def test_replanning_with_latency_starts_from_the_commands_already_sent(robot, stroke_planner):
    """A refined prediction mid-stroke: the new plan starts where the sent commands end, the
    command stream stays within the limits, and the new hit pose is reached at its time."""
    L = LatencyConfig().command_latency_s  # 8 ms: driver delay and next-cycle set point
    second = StrokeRequest(
        REQUEST.p_TB + np.array([0.0, 0.03, -0.02]), REQUEST.v_TB, REQUEST.action, 1.0062
    )
    q_hit, commands, memory = _run_stroke(stroke_planner, 2, L, second=second, t_switch=0.5)
    assert memory.plans == 2 and memory.rejections == 0
    assert memory.trajectory.t_start == pytest.approx(0.5 + L, abs=CONTROL_PERIOD)
    p_target = racket_target(second).X_TR.translation()
    assert np.linalg.norm(robot.X_TR(q_hit).translation() - p_target) < 1e-3
    assert limit_violations(commands, CONTROL_PERIOD) == 0
    # no jump where the new plan takes over: around the switch, the commands' second
    # differences stay within what the acceleration limits allow (a jump in position or in
    # velocity would break it by orders of magnitude)
    k = int(round((0.5 + L) / CONTROL_PERIOD))
    second_diff = np.abs(np.diff(commands[k - 8 : k + 8], n=2, axis=0))
    assert np.all(second_diff <= QDD_MAX * CONTROL_PERIOD**2 * (1.0 + 1e-6) + 1e-12)
    assert second_diff.max() > 0.0  # the arm does change its motion there


def test_planner_rejects_a_negative_command_latency(stroke_planner):
    with pytest.raises(ValueError, match="command_latency_s"):
        StrokePlannerSystem(stroke_planner, command_latency_s=-0.004)
