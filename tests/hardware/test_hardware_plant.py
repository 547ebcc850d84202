"""The hardware plant against the RSI emulator (its own process) with cameras from video files.

The emulator and the driver run in lock-step (no wall clock, no per-cycle deadline), so these
tests do not depend on how the machine schedules threads; one short smoke test keeps the
real-time path (monotonic stamps, the latched clock offset) running, with loose bounds.
:func:`run_stroke` is shared with ``test_rsi_lockstep.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial
from video_fixtures import FPS, HEIGHT, WIDTH, decoded_index, write_video

from ttdrake.hardware.camera_driver import CaptureSource, StereoCameraDriver
from ttdrake.hardware.plant import (
    HARDWARE_PLANT_INPUTS,
    HARDWARE_PLANT_OUTPUTS,
    HardwarePlantConfig,
    build_hardware_plant,
)
from ttdrake.hardware.rsi_driver import RsiDriver, RsiDriverConfig
from ttdrake.hardware.rsi_emulator import (
    RSI_START_Q,
    EmulatorConfig,
    EmulatorProcess,
    EmulatorReport,
)

CYCLE = 0.004
#: The stroke's hitting pose relative to the ready pose (rad): inside the joint limits, the +-90
#: deg window and the workspace fence.
STROKE_OFFSET = np.array([0.6, 0.25, 0.4, 0.8, 0.5, 0.8])


def _cameras(tmp_path) -> StereoCameraDriver:
    left = write_video(tmp_path / "left.avi", range(200))
    right = write_video(tmp_path / "right.avi", range(200))
    return StereoCameraDriver(CaptureSource(left, t_origin=0.0), CaptureSource(right, t_origin=0.0))


def stroke(scale: float = 1.0) -> PiecewisePolynomial:
    """A joint-space stroke: from the ready pose (where RSI starts) to a hitting pose and back,
    0.5 s each way, at rest at both ends (cubic with zero end velocities); at ``scale`` 1 peak
    speeds up to about 2.4 rad/s."""
    q_hit = RSI_START_Q + scale * STROKE_OFFSET
    times = [0.3, 0.8, 1.3]
    knots = np.column_stack([RSI_START_Q, q_hit, RSI_START_Q])
    return PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
        times, knots, np.zeros(6), np.zeros(6)
    )


class RecordingDriver(RsiDriver):
    """An :class:`RsiDriver` that remembers every command handed to it, as (stamp s, q rad)."""

    def __init__(self, config: RsiDriverConfig) -> None:
        super().__init__(config)
        self.commands: list[tuple[float, np.ndarray]] = []

    def set_command(self, q_cmd: np.ndarray, t_command: float | None = None) -> bool:
        self.commands.append((t_command, np.array(q_cmd, dtype=float)))
        return super().set_command(q_cmd, t_command)


@dataclass
class StrokeRun:
    """What one run of :func:`run_stroke` left behind."""

    report: EmulatorReport  #: the emulator's history
    commands: list[tuple[float, np.ndarray]]  #: what the diagram sent: (stamp s, q rad)
    q_measured: np.ndarray  #: the plant's arm.position_measured at the end (rad)
    left_image_index: int  #: frame number shown by camera_left.rgb_image at the end
    offset: float  #: the arm system's clock offset (s): 0 in lock-step
    modes: list[tuple[float, str]]  #: the driver's guard mode changes
    q_start_driver: np.ndarray  #: the start pose the driver saw (rad, through the XML)


def run_stroke(
    tmp_path,
    traj: PiecewisePolynomial,
    t_end: float,
    lockstep: bool = True,
    command_delay_s: float = 0.004,
    lag_cycles: int = 1,
    timeout_cycles: int = 100,
) -> StrokeRun:
    """Drive the hardware plant with ``traj`` from a TrajectorySource until ``t_end`` (s)
    against an :class:`EmulatorProcess`, then close the driver (ramp, Stop). In lock-step the
    Simulator runs as fast as the RSI round trips allow; otherwise it is paced at real time."""
    config = RsiDriverConfig(
        host="127.0.0.1", port=0, lockstep=lockstep, command_delay_s=command_delay_s
    )
    driver = RecordingDriver(config).start()
    builder = DiagramBuilder()
    plant_config = HardwarePlantConfig(
        control_period_s=CYCLE, camera_period_s=1.0 / FPS, image_width=WIDTH, image_height=HEIGHT
    )
    plant = builder.AddSystem(build_hardware_plant(driver, _cameras(tmp_path), plant_config))
    source = builder.AddSystem(TrajectorySource(traj))
    builder.Connect(source.get_output_port(), plant.GetInputPort("arm.position_commanded"))
    sim = Simulator(builder.Build())
    if not lockstep:
        sim.set_target_realtime_rate(1.0)
    sim.Initialize()
    # In lock-step the run ends by the driver's Stop, long before max_cycles.
    cycles = int(round(t_end / CYCLE)) + (1000 if lockstep else 150)
    emulator = EmulatorProcess(
        EmulatorConfig(
            driver_port=driver.address[1],
            lockstep=lockstep,
            lag_cycles=lag_cycles,
            timeout_cycles=timeout_cycles,
            max_cycles=cycles,
            history_cycles=cycles,
        )
    )
    try:
        sim.AdvanceTo(t_end)
        ctx = plant.GetMyContextFromRoot(sim.get_context())
        q_measured = plant.GetOutputPort("arm.position_measured").Eval(ctx).copy()
        image = plant.GetOutputPort("camera_left.rgb_image").Eval(ctx)
        index = decoded_index(image.data[:, :, :3])
        arm = plant.GetSubsystemByName("rsi_arm")
        offset = arm.GetMyContextFromRoot(sim.get_context()).get_discrete_state(1).get_value()[0]
    finally:
        modes = driver.mode_changes()
        q_start = driver.state().q_start
        driver.close()
        report = emulator.join(10.0) or emulator.stop(10.0)
    assert report is not None
    return StrokeRun(report, driver.commands, q_measured, index, offset, modes, q_start)


def test_plant_exports_exactly_the_shared_port_names(tmp_path) -> None:
    driver = RsiDriver(RsiDriverConfig(host="127.0.0.1", port=0))
    plant = build_hardware_plant(driver, _cameras(tmp_path))
    inputs = {plant.get_input_port(i).get_name() for i in range(plant.num_input_ports())}
    outputs = {plant.get_output_port(i).get_name() for i in range(plant.num_output_ports())}
    assert inputs == set(HARDWARE_PLANT_INPUTS) == {"arm.position_commanded"}
    assert (
        outputs
        == set(HARDWARE_PLANT_OUTPUTS)
        == {
            "arm.position_measured",
            "arm.velocity_estimated",
            "camera_left.rgb_image",
            "camera_right.rgb_image",
        }
    )


def test_stroke_through_the_hardware_plant_follows_on_the_emulator(tmp_path) -> None:
    """Lock-step: the axes follow the stroke with exactly the latency of the RSI path."""
    traj = stroke()
    run = run_stroke(tmp_path, traj, 1.8)
    report = run.report
    assert run.offset == 0.0  # context time is the driver's virtual time
    assert report.ended == "stop"  # the driver ramped down (at rest already) and sent Stop=1
    assert report.limit_violations == 0
    assert report.late == 0 and report.max_consecutive_late == 0
    # Images came from the videos at the camera rate: 1.8 s at 100 Hz is frame 180.
    assert abs(run.left_image_index - 180) <= 1
    # The axes follow the stroke 12 ms late: the driver's command delay (one cycle), the
    # correction becoming the next cycle's set point (one) and the servo lag (one). The rest is
    # the XML's resolution (start pose and correction each rounded to 1e-4 deg).
    t = report.t
    q_ref = np.array([traj.value(ti).ravel() for ti in np.clip(t - 3 * CYCLE, 0.0, 1.3)])
    np.testing.assert_allclose(report.q_actual, q_ref, rtol=0, atol=np.deg2rad(2e-4))
    # At rest after the stroke the arm is at the commanded pose, and the plant measures it.
    np.testing.assert_allclose(report.q_actual[-1], traj.value(1.3).ravel(), atol=1e-5)
    np.testing.assert_allclose(run.q_measured, traj.value(1.3).ravel(), atol=1e-5)


def test_real_time_smoke(tmp_path) -> None:
    """The real-time path (no lock-step, Simulator paced at real time): a small stroke gets
    there. Loose bounds: this shared machine may stall a process for tens of ms or more, after
    which the controller holds, the watchdog ramps and the guard resumes; the emulator here
    tolerates 4 s of late cycles so that such a stall does not end RSI."""
    traj = stroke(scale=0.2)
    run = run_stroke(tmp_path, traj, 1.6, lockstep=False, timeout_cycles=1000)
    assert np.isfinite(run.offset) and run.offset > 0.0  # monotonic minus context time
    assert run.report.ended in ("stop", "shutdown")
    assert run.report.limit_violations == 0
    assert run.report.timely >= 10
    # The stroke moves A4 by 0.16 rad; at rest after it the arm is about at the end pose.
    np.testing.assert_allclose(run.q_measured, traj.value(1.3).ravel(), atol=0.02)
