"""The controller side of KUKA RSI, one interpolation cycle at a time, as a pure function.

What a KRC4 does with the PC's reply in each cycle (FACTS.md, "KUKA RSI"), as the emulator
(:mod:`ttdrake.hardware.rsi_emulator`) models it and a simulated plant can reuse:

- corrections are absolute (AXISCORR absolute mode): the target is the start pose plus AK; when a
  cycle gets no timely reply the correction in force is held ("hold last value");
- the correction is clamped to the correction window ``+- correction_window_rad`` (the AXISCORR
  limits), the target to the joint limits, and the set-point step to what the axis speed limits
  allow in one cycle (``v_max * cycle_s``); each clamp is reported, because the controller's
  monitor (AXISCORRMON) stops RSI when one binds;
- the actual axes (AIPos) follow the set point (ASPos) ``lag_cycles`` cycles late (the servo
  lag): the state keeps the last ``lag_cycles + 1`` set points;
- an *acceleration step* is reported (not clamped: the controller passes it on, the drives feel
  it) when a timely reply changes the set-point step by more than ``a_max * cycle_s**2`` from the
  step of the cycle before. A held cycle (no reply) is the controller's own doing and is not
  counted, but the cycle after it is: its step is measured against the held cycle's (zero), so a
  PC side that carries on as if its missed reply had been applied is caught.

The new set point of a cycle is::

    q_sp + clip(clip(q_start + clip(correction, -w, w), q_min, q_max) - q_sp, -v_max dt, v_max dt)

Every clamp comparison allows :data:`CLAMP_TOLERANCE_RAD` (2e-4 deg, twice the 1e-4 deg
resolution of the XML numbers), so a correction that rounds onto a limit in the XML does not count
as clamped; the acceleration check allows :data:`ACCEL_TOLERANCE_RAD` (a second difference of
values rounded to 1e-4 deg is off by up to 2e-4 deg). Angles in rad, times in s. No pydrake: the
emulator runs it in its own process.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ttdrake.hardware.kr6_limits import NUM_JOINTS, JointLimits

#: Tolerance of every clamp comparison (rad): 2e-4 deg, the resolution of the XML numbers.
CLAMP_TOLERANCE_RAD = float(np.deg2rad(2e-4))
#: Tolerance of the acceleration-step check on a second difference of set points (rad).
ACCEL_TOLERANCE_RAD = 2.0 * CLAMP_TOLERANCE_RAD


def _frozen(value: np.ndarray, shape: tuple[int, ...], name: str) -> np.ndarray:
    array = np.array(value, dtype=float)
    if array.shape != shape:
        raise ValueError(f"AxisState.{name} must have shape {shape}, got {array.shape}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class AxisState:
    """What the controller holds between cycles (rad).

    The arrays are read-only copies, so a state can be kept (e.g. recorded) without copying."""

    q_setpoint: np.ndarray  #: (6,) ASPos, the set point in force this cycle
    #: (lag_cycles + 1, 6) set points, oldest first; history[0] is AIPos, the actual axes this
    #: cycle, and history[-1] the set point in force
    history: np.ndarray
    #: (6,) the absolute correction in force (held when a cycle gets no timely reply)
    correction: np.ndarray
    #: (6,) the set-point step of the last cycle (rad); None: at rest (zeros)
    step: np.ndarray | None = None

    def __post_init__(self) -> None:
        history = np.asarray(self.history, dtype=float)
        if history.ndim != 2 or history.shape[0] < 1:
            raise ValueError("AxisState.history needs shape (lag_cycles + 1, 6), lag_cycles >= 0")
        if self.step is None:
            object.__setattr__(self, "step", np.zeros(NUM_JOINTS))
        shapes = {"q_setpoint": (NUM_JOINTS,), "history": (history.shape[0], NUM_JOINTS)}
        shapes["correction"] = (NUM_JOINTS,)
        shapes["step"] = (NUM_JOINTS,)
        for name, shape in shapes.items():
            object.__setattr__(self, name, _frozen(getattr(self, name), shape, name))

    @property
    def lag_cycles(self) -> int:
        """How many cycles AIPos lags the set point."""
        return self.history.shape[0] - 1

    @property
    def q_actual(self) -> np.ndarray:
        """AIPos, the actual axis angles this cycle (rad): ``history[0]``."""
        return self.history[0]


@dataclass(frozen=True)
class ClampFlags:
    """Which of the controller's clamps bound in a cycle (beyond the XML resolution)."""

    window: bool  #: correction clamped to the correction window
    joint_limit: bool  #: set point clamped to the joint limits
    speed: bool  #: set-point step clamped to the per-cycle speed limit
    #: a timely reply changed the set-point step by more than a_max * cycle_s**2 (not a clamp)
    accel: bool = False

    @property
    def any(self) -> bool:
        """True when any clamp bound: the AXISCORRMON monitor would stop RSI. An acceleration
        step is no clamp and is not included."""
        return self.window or self.joint_limit or self.speed


def initial_axis_state(q_start: np.ndarray, lag_cycles: int) -> AxisState:
    """The state at RSI start: set point and every lagged set point at ``q_start`` (rad, 6),
    zero correction. ``lag_cycles`` >= 0."""
    if lag_cycles < 0:
        raise ValueError(f"lag_cycles must be >= 0, got {lag_cycles}")
    q = np.asarray(q_start, dtype=float)
    return AxisState(
        q_setpoint=q, history=np.tile(q, (lag_cycles + 1, 1)), correction=np.zeros(NUM_JOINTS)
    )


def controller_cycle(
    state: AxisState,
    correction: np.ndarray | None,
    q_start: np.ndarray,
    correction_window_rad: float,
    limits: JointLimits,
    cycle_s: float,
) -> tuple[AxisState, ClampFlags]:
    """One interpolation cycle after the reply: `correction` is the reply's AK (rad, absolute)
    or None (late cycle: hold the correction in force). Returns the state of the next cycle
    (its q_setpoint is the new set point, its history[0] the next AIPos) and which clamps fired.

    ``q_start`` is the set point at RSI start (rad, 6), the origin of the absolute corrections;
    ``correction_window_rad`` the AXISCORR +- limit (rad); ``cycle_s`` the interpolation cycle
    (s), which with ``limits.v_max`` (rad/s) sets the largest set-point step and with
    ``limits.a_max`` (rad/s^2) the largest change of step of a commanded cycle.
    """
    held = state.correction if correction is None else np.asarray(correction, dtype=float)
    tol = CLAMP_TOLERANCE_RAD
    w = correction_window_rad
    clamped = np.clip(held, -w, w)
    window = bool(np.any(np.abs(clamped - held) > tol))
    target = np.asarray(q_start, dtype=float) + clamped
    within = np.clip(target, limits.q_min, limits.q_max)
    joint_limit = bool(np.any(np.abs(within - target) > tol))
    q_sp = state.q_setpoint
    step_max = limits.v_max * cycle_s
    wanted = within - q_sp
    step = np.clip(wanted, -step_max, step_max)
    speed = bool(np.any(np.abs(step - wanted) > tol))
    accel = correction is not None and bool(
        np.any(np.abs(step - state.step) > limits.a_max * cycle_s**2 + ACCEL_TOLERANCE_RAD)
    )
    q_new = q_sp + step
    history = np.vstack([state.history[1:], q_new])
    return (
        AxisState(q_setpoint=q_new, history=history, correction=held, step=step),
        ClampFlags(window=window, joint_limit=joint_limit, speed=speed, accel=accel),
    )


__all__ = [
    "ACCEL_TOLERANCE_RAD",
    "CLAMP_TOLERANCE_RAD",
    "AxisState",
    "ClampFlags",
    "controller_cycle",
    "initial_axis_state",
]
