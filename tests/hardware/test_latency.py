"""The latency model and the hardware plant's one clock for camera frames and commands."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from ttdrake.hardware.camera_driver import StereoFrame, TimedFrame
from ttdrake.hardware.latency import LatencyConfig
from ttdrake.hardware.plant import (
    HARDWARE_PLANT_OUTPUTS,
    HARDWARE_PLANT_TIMING_OUTPUTS,
    HardwarePlantConfig,
    add_hardware_plant,
    build_hardware_plant,
)
from ttdrake.hardware.rsi_driver import RsiDriver, RsiDriverConfig
from ttdrake.hardware.rsi_emulator import EmulatorConfig
from ttdrake.kinematics.planner import CONTROL_PERIOD


def test_defaults_match_the_rsi_driver_and_the_ipo_fast_cycle():
    cfg = LatencyConfig()
    assert cfg.driver_command_delay_s == RsiDriverConfig().command_delay_s
    assert cfg.rsi_setpoint_delay_s == EmulatorConfig().cycle_s == CONTROL_PERIOD
    assert cfg.command_latency_s == pytest.approx(0.008)  # driver delay + one 4 ms cycle
    assert cfg.camera_latency_s == 0.0  # simulated cameras: mid-exposure at the context time


def test_camera_latency_is_transfer_plus_half_the_exposure():
    cfg = LatencyConfig(camera_exposure_s=0.002, camera_transfer_s=0.005)
    assert cfg.camera_latency_s == pytest.approx(0.006)
    assert cfg.capture_time(10.0) == pytest.approx(9.994)
    lagged = LatencyConfig(controller_lag_s=0.004, state_age_s=2e-4)
    assert lagged.command_latency_s == pytest.approx(0.012)  # the emulator's default chain
    assert lagged.arm_state_time(5.0) == pytest.approx(4.9998)


@pytest.mark.parametrize("field", [f.name for f in dataclasses.fields(LatencyConfig)])
@pytest.mark.parametrize("bad", [-0.001, float("nan"), float("inf"), "4 ms", True])
def test_rejects_negative_non_finite_and_non_numbers(field, bad):
    with pytest.raises(ValueError, match=f"LatencyConfig.{field}"):
        LatencyConfig(**{field: bad})


def test_loads_from_yaml_with_its_checks():
    # A plain dataclass, so that scenarios load it (yaml_load_typed refuses frozen ones); the
    # loader still runs __post_init__ and names the field.
    from ttdrake.config.loader import ConfigError, load_typed

    cfg = load_typed(LatencyConfig, {"camera_exposure_s": 0.002, "camera_transfer_s": 0.005})
    assert cfg.camera_latency_s == pytest.approx(0.006)
    with pytest.raises(ConfigError, match="rig.yaml: latency.camera_transfer_s: .*>= 0"):
        load_typed(LatencyConfig, {"camera_transfer_s": -1}, where="rig.yaml", prefix="latency")


def test_zero_is_allowed_everywhere():
    cfg = LatencyConfig(**{f.name: 0 for f in dataclasses.fields(LatencyConfig)})
    assert cfg.camera_latency_s == 0.0 and cfg.command_latency_s == 0.0


class LiveCameras:
    """A stand-in for a live StereoCameraDriver: each pair is stamped like a real camera,
    grab time on ``time.monotonic`` minus a known latency; remembers what it stamped."""

    size = (16, 12)

    def __init__(self, latency_s: float) -> None:
        self.latency_s = latency_s
        self.stamps: list[tuple[float, float]] = []

    def read_pair(self) -> StereoFrame:
        t = time.monotonic() - self.latency_s
        rgb = np.zeros((12, 16, 3), np.uint8)
        n = len(self.stamps)
        self.stamps.append((t, t + 1e-4))  # right 0.1 ms after left (software pairing)
        return StereoFrame(TimedFrame(rgb, t, n), TimedFrame(rgb, t + 1e-4, n))


def test_default_plant_ports_unchanged_and_capture_time_on_request():
    driver = RsiDriver(RsiDriverConfig(host="127.0.0.1", port=0))
    for export, expected in (
        (False, set(HARDWARE_PLANT_OUTPUTS)),
        (True, set(HARDWARE_PLANT_OUTPUTS) | set(HARDWARE_PLANT_TIMING_OUTPUTS)),
    ):
        plant = build_hardware_plant(driver, LiveCameras(0.0), export_capture_time=export)
        names = {plant.get_output_port(i).get_name() for i in range(plant.num_output_ports())}
        assert names == expected


def test_capture_time_is_on_the_clock_the_arm_stamps_commands_with():
    """The frame pair's capture time, mapped with the RSI system's own clock offset: exactly the
    stamp minus that offset, so a frame and a command at the same instant get the same time."""
    latency = LatencyConfig(camera_exposure_s=0.002, camera_transfer_s=0.007).camera_latency_s
    cameras = LiveCameras(latency)
    driver = RsiDriver(RsiDriverConfig(host="127.0.0.1", port=0))  # not started: no controller
    builder = DiagramBuilder()
    plant = add_hardware_plant(builder, driver, cameras, HardwarePlantConfig())
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    capture = plant.capture_time
    assert capture.Eval(plant.clock.GetMyContextFromRoot(ctx))[0] == -np.inf  # no frame yet
    sim.AdvanceTo(0.05)
    arm_ctx = plant.arm.GetMyContextFromRoot(ctx)
    offset = plant.arm.GetOutputPort("arm.clock_offset").Eval(arm_ctx)[0]
    assert offset == arm_ctx.get_discrete_state(1).get_value()[0]  # the offset it stamps with
    t_left, t_right = cameras.stamps[-1]
    t_capture = capture.Eval(plant.clock.GetMyContextFromRoot(ctx))[0]
    assert t_capture == pytest.approx(0.5 * (t_left + t_right) - offset, abs=1e-9)
