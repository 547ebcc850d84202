"""The hardware plant: the KR6 over RSI and the stereo cameras, with the simulated plant's ports.

:func:`add_hardware_plant` adds an :class:`~ttdrake.hardware.rsi_system.RsiArmSystem`, a
:class:`~ttdrake.hardware.camera_system.StereoCameraSystem` and a :class:`CaptureClockSystem` to
a builder;
:func:`build_hardware_plant` wraps them in a Diagram that exports exactly the ports of
ARCHITECTURE.md, so a controller diagram cannot tell it from the simulated plant:

========================  ========  =============================================
port                      kind      content
========================  ========  =============================================
arm.position_commanded    input     KR6 joint command (rad, 6)
arm.position_measured     output    KR6 joint angles AIPos (rad, 6)
arm.velocity_estimated    output    joint velocities (rad/s, 6)
camera_left.rgb_image     output    ImageRgba8U
camera_right.rgb_image    output    ImageRgba8U
========================  ========  =============================================

One clock. Camera frames and joint states are stamped on ``time.monotonic`` by their drivers
(frames at mid-exposure, see :mod:`ttdrake.hardware.latency`); the RSI system maps context time
onto that clock with an offset it latches at its first update, and stamps commands with it. The
plant's :class:`CaptureClockSystem` maps the frame pair's capture time back onto the diagram
clock with that same offset (the arm system's ``arm.clock_offset`` output), so the
estimator's measurement times, the hit prediction and the commands share one clock. Its output
``stereo.capture_time`` (s, diagram clock; the mean of the left and right capture times, -inf
before the first pair) can go to ``BallEstimatorSystem``'s ``capture_time`` input
(``add_perception(..., capture_time_port=...)``); ``stereo.capture_times`` (each camera's) to
its ``capture_times`` input, where the estimator pairs the frames across their skew (what the
controller wires when the plant exports it).

Port decision: ARCHITECTURE.md fixes the plant's ports as identical for the simulated and the
hardware plant (the images carry capture timestamps on hardware), and the controller side must
not be able to tell the two apart. So :func:`build_hardware_plant` exports exactly the table
above by default; ``export_capture_time=True`` adds ``stereo.capture_time`` and
``stereo.capture_times`` (:data:`HARDWARE_PLANT_TIMING_OUTPUTS`) for a controller that
compensates the camera latency and the cameras' skew, and a caller of :func:`add_hardware_plant`
can connect ``HardwarePlant.clock``'s ports directly. The
simulated cameras need no such port: they render mid-exposure at the context time. The command
latency is not a port either: give ``LatencyConfig.command_latency_s`` to the StrokePlannerSystem.

The plant needs a Simulator paced at real time (``set_target_realtime_rate(1.0)``): commands are
stamped with their context time on the monotonic clock, and a Simulator that falls behind real
time makes them stale, which the RSI driver's watchdog answers by ramping the arm to rest. The
exception is a lock-step driver and controller (``RsiDriverConfig.lockstep``, e.g. the emulator
with ``EmulatorConfig.lockstep``): the driver's clock is then the diagram clock (offset 0), each
arm update waits for its own RSI cycle, and the Simulator may run at any pace; files replayed with
``CaptureSource(..., t_origin=0.0)`` then give capture times on the diagram clock as they are.
The caller owns the driver and the camera driver (start them before simulating and
``close()`` them after, which ramps down and sends Stop).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import (
    BasicVector,
    Context,
    Diagram,
    DiagramBuilder,
    LeafSystem,
    OutputPort,
)

from ttdrake.hardware.camera_driver import StereoCameraDriver
from ttdrake.hardware.camera_system import StereoCameraSystem
from ttdrake.hardware.rsi_driver import RsiDriver
from ttdrake.hardware.rsi_system import RsiArmSystem

HARDWARE_PLANT_INPUTS = ("arm.position_commanded",)
HARDWARE_PLANT_OUTPUTS = (
    "arm.position_measured",
    "arm.velocity_estimated",
    "camera_left.rgb_image",
    "camera_right.rgb_image",
)
#: Exported in addition with ``build_hardware_plant(..., export_capture_time=True)``.
HARDWARE_PLANT_TIMING_OUTPUTS = ("stereo.capture_time", "stereo.capture_times")


class CaptureClockSystem(LeafSystem):
    """The frame pair's capture times on the diagram clock.

    Inputs ``camera_left.capture_time``, ``camera_right.capture_time`` (``time.monotonic`` s)
    and ``arm.clock_offset`` (s); outputs ``stereo.capture_time`` = mean of the two capture
    times minus the offset (s) and ``stereo.capture_times`` = each camera's (2, s): free-running
    cameras paired in software expose up to a frame apart, and the estimator moves the earlier
    camera's detections to the later time (``BallTracker.step_stereo``). Not finite while either
    is unknown (no frame yet, or before the arm's first update), which the estimator reads as
    "no frame"."""

    def __init__(self) -> None:
        super().__init__()
        self._left = self.DeclareVectorInputPort("camera_left.capture_time", 1)
        self._right = self.DeclareVectorInputPort("camera_right.capture_time", 1)
        self._offset = self.DeclareVectorInputPort("arm.clock_offset", 1)
        self.DeclareVectorOutputPort("stereo.capture_time", 1, self._calc)
        self.DeclareVectorOutputPort("stereo.capture_times", 2, self._calc_each)

    def _times(self, context: Context) -> np.ndarray:
        t = np.array([self._left.Eval(context)[0], self._right.Eval(context)[0]], dtype=float)
        offset = self._offset.Eval(context)[0]
        if not (np.all(np.isfinite(t)) and np.isfinite(offset)):
            return np.full(2, -np.inf)
        return t - offset

    def _calc(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector([np.mean(self._times(context))])

    def _calc_each(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._times(context))


@dataclass
class HardwarePlantConfig:
    """Rates of the hardware plant's discrete systems."""

    control_period_s: float = 0.004  #: arm command / measurement rate (s), the RSI cycle
    camera_period_s: float = 1.0 / 150.0  #: camera read rate (s), the camera frame rate
    image_width: int = 1280  #: px, used when the camera driver has no calibration
    image_height: int = 1024  #: px


@dataclass
class HardwarePlant:
    """The systems added by :func:`add_hardware_plant`."""

    arm: RsiArmSystem
    cameras: StereoCameraSystem
    clock: CaptureClockSystem

    @property
    def capture_time(self) -> OutputPort:
        """``stereo.capture_time``: the frame pair's mid-exposure time on the diagram clock."""
        return self.clock.GetOutputPort("stereo.capture_time")


def add_hardware_plant(
    builder: DiagramBuilder,
    rsi: RsiDriver,
    cameras: StereoCameraDriver,
    config: HardwarePlantConfig | None = None,
    q_initial: np.ndarray | None = None,
) -> HardwarePlant:
    """Add the arm and camera systems for the given (caller-owned) drivers to ``builder``."""
    config = config or HardwarePlantConfig()
    arm = builder.AddNamedSystem(
        "rsi_arm", RsiArmSystem(rsi, config.control_period_s, q_initial=q_initial)
    )
    size = cameras.size or (config.image_width, config.image_height)
    cams = builder.AddNamedSystem(
        "stereo_cameras", StereoCameraSystem(cameras, size[0], size[1], config.camera_period_s)
    )
    clock = builder.AddNamedSystem("capture_clock", CaptureClockSystem())
    for name in ("camera_left.capture_time", "camera_right.capture_time"):
        builder.Connect(cams.GetOutputPort(name), clock.GetInputPort(name))
    builder.Connect(arm.GetOutputPort("arm.clock_offset"), clock.GetInputPort("arm.clock_offset"))
    return HardwarePlant(arm=arm, cameras=cams, clock=clock)


def build_hardware_plant(
    rsi: RsiDriver,
    cameras: StereoCameraDriver,
    config: HardwarePlantConfig | None = None,
    q_initial: np.ndarray | None = None,
    export_capture_time: bool = False,
) -> Diagram:
    """A Diagram named "hardware_plant" exporting exactly the ports of ARCHITECTURE.md, plus
    ``stereo.capture_time`` with ``export_capture_time`` (see the module docstring)."""
    builder = DiagramBuilder()
    plant = add_hardware_plant(builder, rsi, cameras, config, q_initial)
    builder.ExportInput(plant.arm.GetInputPort("arm.position_commanded"), "arm.position_commanded")
    for name in HARDWARE_PLANT_OUTPUTS[:2]:
        builder.ExportOutput(plant.arm.GetOutputPort(name), name)
    for name in HARDWARE_PLANT_OUTPUTS[2:]:
        builder.ExportOutput(plant.cameras.GetOutputPort(name), name)
    if export_capture_time:
        for name in HARDWARE_PLANT_TIMING_OUTPUTS:
            builder.ExportOutput(plant.clock.GetOutputPort(name), name)
    diagram = builder.Build()
    diagram.set_name("hardware_plant")
    return diagram
