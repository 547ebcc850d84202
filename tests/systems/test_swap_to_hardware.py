"""The sim -> hardware swap: the very controller diagram of the simulated closed loop, against
the hardware plant with the RSI emulator in its own process (lock-step) and cameras replaying
videos rendered from a simulated serve, played by the same episode loop.

The controller detects the ball in the videos, predicts the hit, decides, plans, and the
emulator's axes follow the planned stroke: the racket, from the emulator's measured joints, is
where the plan put it at the predicted hit time, without a watchdog ramp or a clamped command.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ttdrake.estimation.camera_model import default_stereo_rig
from ttdrake.hardware.camera_driver import CaptureSource, StereoCameraDriver
from ttdrake.hardware.plant import HardwarePlantConfig, build_hardware_plant
from ttdrake.hardware.rsi_driver import RsiDriver, RsiDriverConfig
from ttdrake.hardware.rsi_emulator import EmulatorConfig, EmulatorProcess
from ttdrake.kinematics.robot import build_robot_model
from ttdrake.learning.aprg import AprgAgent, AprgConfig
from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.simulate import trajectories
from ttdrake.scenarios import make_scenario
from ttdrake.systems.camera_sim import HIDDEN, SceneRenderer
from ttdrake.systems.closed_loop import BallDraw, build_hardware_loop
from ttdrake.systems.controller import ControllerConfig
from ttdrake.systems.episodes import run_episode
from ttdrake.systems.sim_arm import SIM_LATENCY

FPS = 150.0
T_LAUNCH = 0.2  # s, the serve leaves the server's racket this long into the videos
CYCLE = 0.004


def _render_serve(tmp_path, rig, seed: int = 5):
    """Videos (lossless FFV1) of a simulated serve seen by the rig, frame k at k / FPS s; the
    ball's true hit time and state."""
    balls = make_scenario("serve", physics="realistic").sample(np.random.default_rng(seed), 1)
    world = PhysicsConfig.named("realistic")
    duration = float(balls.hit_time[0]) + 0.6
    _, states = trajectories(balls.start_state, duration, 1.0 / FPS, world)
    renderer = SceneRenderer(rig)
    n_frames = int(round((T_LAUNCH + duration) * FPS))
    writers = {
        cam.name: cv2.VideoWriter(
            str(tmp_path / f"{cam.name}.avi"),
            cv2.VideoWriter_fourcc(*"FFV1"),
            FPS,
            (cam.width, cam.height),
        )
        for cam in rig.cameras
    }
    for k in range(n_frames):
        i = k - int(round(T_LAUNCH * FPS))
        p = states[i, 0, :3] if 0 <= i < len(states) else HIDDEN
        for name, rgb in renderer.render({"ball": p}).items():
            writers[name].write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    for w in writers.values():
        w.release()
    return T_LAUNCH + float(balls.hit_time[0]), balls.hit_state[0], balls.goal[0]


@pytest.fixture(scope="module")
def swap_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("swap")
    rig = default_stereo_rig(640, 512, FPS, dist=(0.0, 0.0, 0.0, 0.0, 0.0))
    t_hit, hit_state, goal = _render_serve(tmp, rig)
    cameras = StereoCameraDriver(
        CaptureSource(tmp / "camera_left.avi", fps=FPS, t_origin=0.0),
        CaptureSource(tmp / "camera_right.avi", fps=FPS, t_origin=0.0),
    )
    driver = RsiDriver(RsiDriverConfig(host="127.0.0.1", port=0, lockstep=True)).start()
    plant = build_hardware_plant(
        driver,
        cameras,
        HardwarePlantConfig(CYCLE, 1.0 / FPS, rig.left.width, rig.left.height),
        export_capture_time=True,
    )
    # A pretested action, no exploration noise: the swap is about the diagram, not learning.
    agent = AprgAgent(AprgConfig(warmup_std=0.0, warmup_action=(0.0, 0.7, 0.0)))
    config = ControllerConfig(latency=SIM_LATENCY, goal=tuple(goal))
    loop = build_hardware_loop(agent, plant, rig, config, realtime_rate=None)
    emulator = EmulatorProcess(
        EmulatorConfig(driver_port=driver.address[1], lockstep=True, history_cycles=2000)
    )
    draw = BallDraw(index=0, goal=goal, hit_time=t_hit)  # the ball is in the videos
    model = build_robot_model()
    try:
        result = run_episode(loop, agent, draw, learn=False, model=model)
        planner = loop.controller.planner
        records = planner.memory(planner.GetMyContextFromRoot(loop.context)).records
        stats = driver.stats()
    finally:
        driver.close()
        report = emulator.join(10.0) or emulator.stop(10.0)
    return dict(
        result=result,
        records=records,
        stats=stats,
        report=report,
        model=model,
        t_hit=t_hit,
        hit_state=hit_state,
    )


def test_controller_detects_predicts_and_plans_on_the_hardware_plant(swap_run):
    result, records = swap_run["result"], swap_run["records"]
    assert result.decisions >= 2  # an early decision and at least one refinement
    committed = [r for r in records if r.feasible]
    assert committed, [r.reason for r in records]
    final = committed[-1]
    # the prediction the executed plan used is the true hit, to the tracker's accuracy
    assert abs(final.t_hit - swap_run["t_hit"]) < 0.005  # s
    assert np.linalg.norm(final.request[:3] - swap_run["hit_state"][:3]) < 0.02  # m
    assert result.stroked


def test_the_emulators_axes_put_the_racket_where_the_plan_did(swap_run):
    report, stats, model = swap_run["report"], swap_run["stats"], swap_run["model"]
    committed = [r for r in swap_run["records"] if r.feasible]
    plan = committed[-1].plan
    # Lock-step: cycle k of the emulator is at k * 4 ms on the diagram clock (offset 0).
    q_hit = np.array([np.interp(plan.t_hit, report.t, report.q_actual[:, j]) for j in range(6)])
    error = np.linalg.norm(model.X_TR(q_hit).translation() - plan.target.X_TR.translation())
    assert error < 0.005, error  # m
    # the arm did swing: the racket moved by tens of centimetres to get there
    p_ready = model.X_TR(report.q_actual[0]).translation()
    assert np.linalg.norm(model.X_TR(q_hit).translation() - p_ready) > 0.05
    # no watchdog ramp, no clamped command, no controller-side clamp, every cycle on time
    assert stats.guard.ramp_cycles == 0  # read before close(), whose stop ramps
    assert stats.guard.position_clamped == 0 and stats.guard.speed_clamped == 0
    assert stats.guard.fence_rejected == 0 and stats.guard.jumps_smoothed == 0
    assert report.limit_violations == 0 and report.late == 0
