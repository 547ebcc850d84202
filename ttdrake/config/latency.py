"""Known latencies of the hardware loop: when a camera frame was exposed, and when a command acts.

Two delays matter for hitting a ball that moves at 5 m/s (1 ms is 5 mm):

- Cameras. A frame shows the ball over its exposure, so the measurement belongs to mid-exposure;
  the frame reaches the PC (``grab()`` returns) ``camera_transfer_s`` after the exposure ends
  (sensor readout, USB/GigE transfer, driver). ``camera_latency_s`` = transfer + exposure / 2 is
  what ``CaptureSource(latency_s=...)`` subtracts from the grab time to stamp mid-exposure, and the
  constant the estimator subtracts from its own clock when no capture time is wired (simulated
  cameras render mid-exposure at the context time: latency 0).
- Commands. A joint command sampled by the plant at time t (the RSI system stamps it with t) is
  where the axes are at t + ``command_latency_s``: the PC driver evaluates commands
  ``driver_command_delay_s`` in the past (``RsiDriverConfig.command_delay_s``), a correction sent
  in RSI cycle k becomes the controller's set point in cycle k + 1 (``rsi_setpoint_delay_s``, one
  4 ms IPO_FAST cycle), and the axes follow the set point after the controller's own
  interpolation and servo delay (``controller_lag_s``; the emulator's ``lag_cycles`` x cycle).
  ``StrokePlannerSystem(command_latency_s=...)`` commands that far ahead.

``state_age_s``: AIPos is the axis state when the controller sent its ``<Rob>`` datagram; the
driver stamps it with the kernel receive time, so the state belongs to ``t_received -
state_age_s`` (network transit and the controller's send path, well under a millisecond on a
direct cable). The diagram plans from its own commanded trajectory and does not read this yet.

All values are seconds, finite and >= 0; anything else is a ``ValueError`` naming the field.
A plain (mutable) dataclass, so that scenarios load it with ``yaml_load_typed``
(``controller.latency``, ``plant.sim.latency``); ``ttdrake.hardware.latency`` re-exports it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields


@dataclass
class LatencyConfig:
    """Latencies of the cameras and of the RSI command path (s)."""

    camera_exposure_s: float = 0.0  #: shutter time (s); the measurement belongs to mid-exposure
    camera_transfer_s: float = 0.0  #: end of exposure to grab() returning (s)
    driver_command_delay_s: float = 0.004  #: RsiDriverConfig.command_delay_s (s)
    rsi_setpoint_delay_s: float = 0.004  #: correction of cycle k is the set point of k + 1 (s)
    controller_lag_s: float = 0.0  #: controller interpolation / servo lag, set point to axes (s)
    state_age_s: float = 0.0  #: age of AIPos when its datagram was received (s)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(
                    f"LatencyConfig.{f.name} must be a number of seconds, got {value!r}"
                )
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f"LatencyConfig.{f.name} must be finite and >= 0 s, got {value!r}")

    @property
    def camera_latency_s(self) -> float:
        """Grab time minus mid-exposure time (s): the camera driver's ``latency_s``."""
        return self.camera_transfer_s + 0.5 * self.camera_exposure_s

    @property
    def command_latency_s(self) -> float:
        """From the plant sampling a command to the axes being there (s)."""
        return self.driver_command_delay_s + self.rsi_setpoint_delay_s + self.controller_lag_s

    def capture_time(self, t_grab: float) -> float:
        """Mid-exposure time (s) of a frame whose grab returned at ``t_grab`` (s)."""
        return t_grab - self.camera_latency_s

    def arm_state_time(self, t_received: float) -> float:
        """Time (s) the axis state belongs to, for a datagram received at ``t_received`` (s)."""
        return t_received - self.state_age_s


def sim_latency() -> LatencyConfig:
    """The simulated arm's latencies (a new object each call): the RSI emulator's one cycle of
    controller lag on top of the driver delay and the set-point cycle
    (``ttdrake.systems.sim_arm`` explains the choice)."""
    return LatencyConfig(controller_lag_s=0.004)


#: The simulated arm's latencies; copy it (``sim_latency()``) before changing a field.
SIM_LATENCY = sim_latency()

__all__ = ["SIM_LATENCY", "LatencyConfig", "sim_latency"]
