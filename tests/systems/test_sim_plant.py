"""The simulated plant: its ports, its arm's latency, the racket contact from the arm's motion,
and the fast cameras."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from ttdrake.estimation.camera_model import default_stereo_rig
from ttdrake.hardware.camera_driver import CaptureSource, StereoCameraDriver
from ttdrake.hardware.plant import (
    HARDWARE_PLANT_INPUTS,
    HARDWARE_PLANT_OUTPUTS,
    HARDWARE_PLANT_TIMING_OUTPUTS,
    build_hardware_plant,
)
from ttdrake.hardware.rsi_driver import RsiDriver, RsiDriverConfig
from ttdrake.kinematics.kr6 import Q_READY
from ttdrake.kinematics.planner import StrokePlanner, StrokeRequest
from ttdrake.physics.stroke import return_outcome, stroke_outcome_from_action
from ttdrake.scenarios import make_scenario
from ttdrake.systems.episodes import AFTER_CONTACT_S
from ttdrake.systems.sim_arm import SIM_LATENCY, SimulatedArm
from ttdrake.systems.sim_cameras import FastCameraConfig, FastStereoCameras
from ttdrake.systems.sim_plant import (
    FAST_CAMERA_OUTPUTS,
    SIM_ONLY_OUTPUTS,
    SimPlantConfig,
    build_simulated_plant,
)
from ttdrake.systems.stroke_planner import StrokePlannerSystem


def _names(diagram):
    return (
        {diagram.get_input_port(i).get_name() for i in range(diagram.num_input_ports())},
        {diagram.get_output_port(i).get_name() for i in range(diagram.num_output_ports())},
    )


@pytest.mark.parametrize("capture_time", [False, True])
def test_simulated_plant_has_the_hardware_plants_ports(tmp_path, capture_time):
    import cv2

    for side in ("l", "r"):
        (tmp_path / side).mkdir()
        cv2.imwrite(str(tmp_path / side / "0.png"), np.zeros((8, 8, 3), np.uint8))
    cams = StereoCameraDriver(
        CaptureSource(tmp_path / "l", fps=100.0, t_origin=0.0),
        CaptureSource(tmp_path / "r", fps=100.0, t_origin=0.0),
    )
    driver = RsiDriver(RsiDriverConfig(host="127.0.0.1", port=0))
    hw_in, hw_out = _names(build_hardware_plant(driver, cams, export_capture_time=capture_time))
    assert hw_in == set(HARDWARE_PLANT_INPUTS)
    timing = set(HARDWARE_PLANT_TIMING_OUTPUTS) if capture_time else set()
    assert hw_out == set(HARDWARE_PLANT_OUTPUTS) | timing

    rig = default_stereo_rig(160, 128)
    rendered = build_simulated_plant(
        SimPlantConfig(cameras="rendered", rig=rig, export_capture_time=capture_time)
    )
    sim_in, sim_out = _names(rendered.diagram)
    assert sim_in == hw_in
    assert sim_out - set(SIM_ONLY_OUTPUTS) == hw_out
    # the fast cameras hand over the detections the detector would have found instead
    fast = build_simulated_plant(SimPlantConfig(cameras="fast", export_capture_time=capture_time))
    fast_in, fast_out = _names(fast.diagram)
    images = {"camera_left.rgb_image", "camera_right.rgb_image"}
    assert fast_in == hw_in
    assert fast_out - set(SIM_ONLY_OUTPUTS) == (hw_out - images) | set(FAST_CAMERA_OUTPUTS)


def test_simulated_arm_is_at_a_command_exactly_one_command_latency_later():
    """A smooth joint motion commanded every 4 ms: the axes (AIPos) follow it 12 ms late (the
    driver's command delay, the controller's next-cycle set point, one cycle of servo lag), to
    rounding, and the guard and the controller never clamp."""
    arm = SimulatedArm(Q_READY, 0.004, SIM_LATENCY)
    assert arm.command_latency_s == pytest.approx(SIM_LATENCY.command_latency_s) == 0.012
    times = np.linspace(0.0, 1.0, 11)
    # Within the acceleration limits from the start (zero end derivatives): at most 11.3, 5.7,
    # 22.6, 45, 45, 68 rad/s^2 (A1..A6) against 21.7, 6.9, 31.4, 133, 136, 268. The guard
    # shapes steeper starts, so the axes would not be at the command exactly.
    knots = np.array(
        [Q_READY + 0.3 * np.sin(2.0 * t) * np.array([0.5, -0.25, 1, 2, -2, 3]) for t in times]
    )
    traj = PiecewisePolynomial.CubicShapePreserving(times, knots.T, True)
    builder = DiagramBuilder()
    source = builder.AddSystem(TrajectorySource(traj))
    system = builder.AddSystem(arm)
    builder.Connect(source.get_output_port(), system.GetInputPort("arm.position_commanded"))
    log = LogVectorOutput(system.GetOutputPort("arm.position_measured"), builder, 0.004)
    sim = Simulator(builder.Build())
    sim.AdvanceTo(1.0)
    data = log.FindLog(sim.get_context())
    t, q = data.sample_times(), data.data().T
    # The command the plant samples at cycle k is the source's value at t_k. A logger publishes
    # before the updates of its own time, so its sample at t shows AIPos of the cycle before.
    ok = t >= 0.02
    want = np.array([traj.value(s - 0.004 - 0.012).ravel() for s in t[ok]])
    np.testing.assert_allclose(q[ok], want, atol=1e-12)
    memory = arm.memory(arm.GetMyContextFromRoot(sim.get_context()))
    assert memory.controller_clamps == 0
    assert memory.guard_counters.position_clamped == 0


def test_the_guard_keeps_a_command_beyond_the_window_from_the_controller():
    """A command 120 deg beyond the start pose on A1: the PC-side guard clamps it to the +-90
    deg window, so the controller's own monitor never fires (it would stop RSI)."""
    builder = DiagramBuilder()
    target = Q_READY + np.deg2rad([120.0, 0, 0, 0, 0, 0])
    source = builder.AddSystem(ConstantVectorSource(target))
    arm = builder.AddSystem(SimulatedArm())
    builder.Connect(source.get_output_port(), arm.GetInputPort("arm.position_commanded"))
    sim = Simulator(builder.Build())
    sim.AdvanceTo(2.0)
    memory = arm.memory(arm.GetMyContextFromRoot(sim.get_context()))
    np.testing.assert_allclose(memory.q_measured[0], Q_READY[0] + np.deg2rad(90.0), atol=1e-9)
    assert memory.guard_counters.position_clamped > 0
    assert memory.window_clamps == 0 and memory.controller_clamps == 0


def _play_stroke(scenario: str, seed: int, latency_s: float, world: str = "realistic"):
    """A scenario ball launched into the simulated plant and a stroke planned for its true
    hitting state; returns (the one-step environment's outcome, the plant's true outcome)."""
    balls = make_scenario(scenario, physics=world).sample(np.random.default_rng(seed), 1)
    action = np.array([0.05, 0.35, 1.3])
    t_launch = 0.3
    t_hit = t_launch + float(balls.hit_time[0])
    request = StrokeRequest(balls.hit_state[0, :3], balls.hit_state[0, 3:6], action, t_hit)
    plant = build_simulated_plant(SimPlantConfig(world=world))
    builder = DiagramBuilder()
    sim_plant = builder.AddSystem(plant.diagram)
    planner = builder.AddSystem(StrokePlannerSystem(StrokePlanner(), command_latency_s=latency_s))
    stroke = builder.AddSystem(ConstantVectorSource(np.full(10, np.nan)))
    builder.Connect(stroke.get_output_port(), planner.GetInputPort("stroke"))
    builder.Connect(
        planner.GetOutputPort("arm.position_commanded"),
        sim_plant.GetInputPort("arm.position_commanded"),
    )
    builder.Connect(
        sim_plant.GetOutputPort("arm.position_measured"),
        planner.GetInputPort("arm.position_measured"),
    )
    log = LogVectorOutput(sim_plant.GetOutputPort("ball.state_truth"), builder, 1e-3)
    sim = Simulator(builder.Build())
    ctx = sim.get_mutable_context()
    sim.AdvanceTo(t_launch)
    plant.launch(ctx, balls.start_state[0])
    src_ctx = stroke.GetMyMutableContextFromRoot(ctx)
    stroke.get_mutable_source_value(src_ctx).set_value(request.as_vector())
    sim.AdvanceTo(t_hit + 0.1)
    assert planner.memory(planner.GetMyContextFromRoot(ctx)).plans == 1
    data = log.FindLog(ctx)
    times, truth = data.sample_times(), data.data().T
    goal_x = 2.0
    want = stroke_outcome_from_action(balls.hit_state, action[None], goal_x, plant.config.physics())
    k = np.flatnonzero((truth[:, 3] > 0.0) & (times > t_launch))
    if k.size == 0:
        return want, None
    j = int(np.searchsorted(times, times[k[0]] + AFTER_CONTACT_S))
    z_max = truth[k[0] - 1 : j + 1, 2].max()
    got = return_outcome(truth[j], True, truth[k[0] - 1, 0], goal_x, plant.config.physics(), z_max)
    return want, got


@pytest.mark.parametrize("scenario, seed", [("serve", 3), ("machine_fixed", 4)])
def test_the_arm_returns_the_ball_as_the_ideal_racket_does_when_on_time(scenario, seed):
    """The arm's executed stroke (the planner's trajectory through the simulated controller,
    the racket pose and contact-point velocity from its joints at every 1 ms) returns the ball
    to within millimetres of the one-step environment's idealised racket; the same stroke
    12 ms late (the planner told the plant has no latency) or 12 ms early (told twice the
    latency) returns it elsewhere. (The wind-up's swing reaches the hit velocity with no
    acceleration left, so the racket state changes little over 12 ms: the landing moves by
    millimetres to centimetres, most where the racket arrives early.)"""
    want, got = _play_stroke(scenario, seed, SIM_LATENCY.command_latency_s)
    assert got is not None and bool(got.returned[0]) == bool(want.returned[0])
    on_time = np.linalg.norm(got.landing_point[0] - want.landing_point[0])
    assert on_time < 0.005, on_time  # m
    for latency_s in (0.0, 2.0 * SIM_LATENCY.command_latency_s):
        want_off, got_off = _play_stroke(scenario, seed, latency_s)
        off = (
            np.inf
            if got_off is None
            else np.linalg.norm(got_off.landing_point[0] - want_off.landing_point[0])
        )
        assert off > 3.0 * on_time and off > 0.005, (latency_s, off, on_time)


def test_fast_cameras_project_the_ball_with_the_detectors_error_and_latency():
    rig = default_stereo_rig(640, 512)
    latency = 0.008
    cfg = FastCameraConfig(pixel_error_rms_px=0.45, drop_probability=0.05, latency_s=latency)
    builder = DiagramBuilder()

    def ball(t):
        return np.array([2.0 - 4.0 * t, 0.1, 0.3, -4.0, 0.0, 0.0, 0, 0, 0])

    times = np.linspace(0.0, 0.5, 51)
    traj = PiecewisePolynomial.FirstOrderHold(times, np.array([ball(t) for t in times]).T)
    source = builder.AddSystem(TrajectorySource(traj))
    cams = builder.AddSystem(FastStereoCameras(rig, cfg, seed=1))
    builder.Connect(source.get_output_port(), cams.GetInputPort("ball.state_truth"))
    sim = Simulator(builder.Build())
    ctx = cams.GetMyContextFromRoot(sim.get_context())
    errors, drops, frames = [], 0, 0
    for k in range(3, 70):
        sim.AdvanceTo(k / rig.left.rate_hz + 1e-6)
        t_capture = cams.GetOutputPort("stereo.capture_time").Eval(ctx)[0]
        # the newest frame delivered: exposed at a frame time at least the latency ago
        assert sim.get_context().get_time() - latency - 1.0 / rig.left.rate_hz <= t_capture
        assert t_capture <= sim.get_context().get_time() - latency + 1e-9
        dets = cams.GetOutputPort("stereo.detections").Eval(ctx)
        for cam, d in zip(rig.cameras, dets, strict=True):
            frames += 1
            if not d:
                drops += 1
                continue
            errors.append(np.array([d[0].u, d[0].v]) - cam.project(ball(t_capture)[:3]))
    rms = np.sqrt(np.mean(np.sum(np.square(errors), axis=1)))
    assert 0.3 < rms < 0.6, rms
    assert 0 < drops < 0.2 * frames


@pytest.mark.parametrize("scenario", ["serve", "machine_oscillating", "recorded_rallies"])
def test_every_scenarios_ball_reaches_its_hitting_state_from_its_start(scenario, request):
    """The launcher puts ``start_state`` into BallFlight: flown with the world's physics for
    ``hit_time`` it is at the scenario's hitting state (recorded balls start from their record,
    their launch being unknown)."""
    from ttdrake.physics.config import PhysicsConfig
    from ttdrake.physics.simulate import fly_to_plane
    from ttdrake.physics.table import HIT_PLANE_X
    from ttdrake.systems.closed_loop import ScenarioBalls

    overrides = {"physics": "realistic"}
    if scenario == "recorded_rallies":
        overrides["path"] = str(request.getfixturevalue("rallies_path"))
    balls = ScenarioBalls(make_scenario(scenario, **overrides), seed=4)
    for i in range(3):
        d = balls.draw(i)
        assert np.all(np.isfinite(d.start)) and np.isfinite(d.hit_time)
        arrival = fly_to_plane(d.start, HIT_PLANE_X, PhysicsConfig.named("realistic"))
        np.testing.assert_allclose(arrival.state[0], d.hit_state, atol=1e-9)
        assert arrival.time[0] == pytest.approx(d.hit_time, abs=1e-9)
