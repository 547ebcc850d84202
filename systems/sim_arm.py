"""The simulated KR6 on its controller, and the racket's motion from its joints.

:class:`SimulatedArm` is the arm half of the simulated plant. Its ports are the hardware arm's
(``RsiArmSystem``): input ``arm.position_commanded``, outputs ``arm.position_measured`` (AIPos)
and ``arm.velocity_estimated``. Between them it runs the very command path of the hardware
plant, minus the network, so that the same controller hits on both:

1. the PC-side driver: the command evaluated ``LatencyConfig.driver_command_delay_s`` in the past
   (whole cycles; the RSI driver's ``command_delay_s``) and shaped by
   :class:`~ttdrake.hardware.rsi_guard.MotionGuard` (joint limits, the correction window, the
   workspace fence, the per-cycle step, the watchdog ramp);
2. the controller: :func:`~ttdrake.hardware.rsi_controller_model.controller_cycle`, the same pure
   function the RSI emulator runs (absolute corrections clamped to the +-90 deg window around
   the start pose, the joint limits and the per-cycle speed step; the set point of the next
   cycle; the servo lag of ``lag_cycles``).

Latency (the question every simulated plant must answer): a command sampled at t is where the
axes are at t + ``LatencyConfig.command_latency_s`` = driver delay (one 4 ms cycle) + the
controller's next-cycle set point (one cycle) + the servo lag (``controller_lag_s``, one cycle by
default in :data:`SIM_LATENCY`, the emulator's ``lag_cycles = 1``). Why these: they are the
hardware path's own delays, so ``StrokePlannerSystem(command_latency_s=L)`` with the same
``LatencyConfig`` places the racket at the hit on the simulated plant, on the emulator and (with
the controller lag measured) on the robot. KUKA does not publish the servo lag; one cycle is the
emulator's model, and a test checks the 12 ms end to end.

Between two cycles the axes move linearly from one AIPos to the next (the controller
interpolates its set points): the output ``arm.joint_state`` ([q, qd] at the context time,
12 values, sim-only: not exported by the plant) drives the racket, the geometry and the
ball contact at the ball's 1 ms steps.

:class:`RacketKinematics` turns ``arm.joint_state`` into the racket frame's pose X_TR and
spatial velocity [w_TR; v_TR] (frame T) with the plant's MultibodyPlant, the inputs of
``BallFlight``.

All state is in the context (one abstract value per system). Angles rad, times s.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Frame, JacobianWrtVariable, ModelInstanceIndex
from pydrake.systems.framework import BasicVector, Context, LeafSystem, State

from ttdrake.config.latency import SIM_LATENCY, LatencyConfig
from ttdrake.hardware.kr6_limits import KR6_LIMITS, JointLimits
from ttdrake.hardware.rsi_controller_model import (
    AxisState,
    controller_cycle,
    initial_axis_state,
)
from ttdrake.hardware.rsi_guard import GuardConfig, GuardCounters, MotionGuard
from ttdrake.kinematics.kr6 import Q_READY

# SIM_LATENCY (ttdrake.config.latency), the latency of the simulated command path: the driver's
# one-cycle command delay, the controller's next-cycle set point and one cycle of servo lag (the
# emulator's lag_cycles = 1).


def whole_cycles(seconds: float, cycle_s: float, name: str) -> int:
    """``seconds`` as a whole number of cycles; a ValueError naming ``name`` otherwise."""
    n = seconds / cycle_s
    if not math.isfinite(n) or n < 0 or abs(n - round(n)) > 1e-9:
        raise ValueError(f"{name} = {seconds} s must be a whole number of {cycle_s} s cycles")
    return int(round(n))


@dataclass
class ArmMemory:
    """The simulated arm's state between cycles (rad, rad/s, s)."""

    axis: AxisState  #: the controller's set points and servo lag
    guard: MotionGuard  #: the PC-side guard (its own mode and output)
    commands: list[np.ndarray] = field(default_factory=list)  #: newest last, the driver's history
    q_measured: np.ndarray = field(default_factory=lambda: np.zeros(6))  #: AIPos this cycle
    q_next: np.ndarray = field(default_factory=lambda: np.zeros(6))  #: AIPos next cycle
    v_estimated: np.ndarray = field(default_factory=lambda: np.zeros(6))  #: from AIPos steps
    t_cycle: float = 0.0  #: time of the last cycle (s)
    window_clamps: int = 0  #: cycles whose correction the controller clamped to its window
    joint_limit_clamps: int = 0  #: cycles whose set point it clamped to the joint limits
    speed_clamps: int = 0  #: cycles whose set-point step it clamped to the speed limits
    cycles: int = 0

    def __deepcopy__(self, memo) -> ArmMemory:
        # Drake copies abstract state before every update; ``_update`` replaces every field
        # and deep-copies the guard itself before stepping it, so a shallow copy is faithful.
        return copy.copy(self)

    @property
    def controller_clamps(self) -> int:
        """Cycles in which any controller clamp bound (the AXISCORRMON monitor stops RSI)."""
        return self.window_clamps + self.joint_limit_clamps + self.speed_clamps

    @property
    def guard_counters(self) -> GuardCounters:
        return self.guard.counters


class SimulatedArm(LeafSystem):
    """The KR6 and its RSI controller, simulated (see the module docstring)."""

    def __init__(
        self,
        q_start: np.ndarray | None = None,
        cycle_s: float = 0.004,
        latency: LatencyConfig | None = None,
        guard: GuardConfig | None = None,
        limits: JointLimits | None = None,
    ) -> None:
        """``q_start`` None: the ready pose; ``latency`` None: ``SIM_LATENCY``; ``limits``
        None: the KR6's controller-side limits."""
        super().__init__()
        q_start = Q_READY if q_start is None else q_start
        latency = SIM_LATENCY if latency is None else latency
        limits = KR6_LIMITS if limits is None else limits
        guard = guard or GuardConfig(cycle_s=cycle_s)
        if abs(guard.cycle_s - cycle_s) > 1e-12:
            raise ValueError(f"GuardConfig.cycle_s {guard.cycle_s} must equal cycle_s {cycle_s}")
        if abs(latency.rsi_setpoint_delay_s - cycle_s) > 1e-12:
            raise ValueError(
                "LatencyConfig.rsi_setpoint_delay_s must be one cycle: the controller applies a "
                f"correction in the next cycle ({cycle_s} s)"
            )
        self._delay = whole_cycles(
            latency.driver_command_delay_s, cycle_s, "driver_command_delay_s"
        )
        self._lag = whole_cycles(latency.controller_lag_s, cycle_s, "controller_lag_s")
        self._q_start = np.asarray(q_start, dtype=float).copy()
        self._cycle = float(cycle_s)
        self._latency = latency
        self._guard_config = guard
        self._limits = limits
        q0 = self._q_start
        memory = ArmMemory(
            axis=initial_axis_state(q0, self._lag),
            guard=MotionGuard(guard, q0),
            q_measured=q0.copy(),
            q_next=q0.copy(),
        )
        self._command = self.DeclareVectorInputPort("arm.position_commanded", 6)
        self._memory = self.DeclareAbstractState(AbstractValue.Make(memory))
        self.DeclarePeriodicUnrestrictedUpdateEvent(cycle_s, 0.0, self._update)
        state = {self.all_state_ticket()}
        self.DeclareVectorOutputPort(
            "arm.position_measured",
            6,
            lambda c, out: out.SetFromVector(self.memory(c).q_measured),
            prerequisites_of_calc=state,
        )
        self.DeclareVectorOutputPort(
            "arm.velocity_estimated",
            6,
            lambda c, out: out.SetFromVector(self.memory(c).v_estimated),
            prerequisites_of_calc=state,
        )
        self.DeclareVectorOutputPort(
            "arm.joint_state",
            12,
            self._calc_joint_state,
            prerequisites_of_calc=state | {self.time_ticket()},
        )
        self.DeclareVectorOutputPort(
            "arm.positions",
            6,
            lambda c, out: out.SetFromVector(self.joint_state(c, c.get_time())[:6]),
            prerequisites_of_calc=state | {self.time_ticket()},
        )

    @property
    def q_start(self) -> np.ndarray:
        """The pose RSI started from, the centre of the correction window (rad)."""
        return self._q_start.copy()

    @property
    def cycle_s(self) -> float:
        return self._cycle

    @property
    def command_latency_s(self) -> float:
        """From a sampled command to the axes being there (s)."""
        return self._cycle * (self._delay + 1 + self._lag)

    def memory(self, context: Context) -> ArmMemory:
        """The arm's state in ``context`` (read-only use)."""
        return context.get_abstract_state(self._memory).get_value()

    def joint_state(self, context: Context, t: float) -> np.ndarray:
        """[q, qd] (rad, rad/s) of the axes at time t within the current cycle."""
        m = self.memory(context)
        s = min(max((t - m.t_cycle) / self._cycle, 0.0), 1.0)
        q = m.q_measured + s * (m.q_next - m.q_measured)
        qd = (m.q_next - m.q_measured) / self._cycle
        return np.concatenate([q, qd])

    def _calc_joint_state(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self.joint_state(context, context.get_time()))

    def _update(self, context: Context, state: State) -> None:
        old = self.memory(context)
        m = copy.copy(old)
        m.guard = copy.deepcopy(old.guard)
        commands = list(old.commands)
        if self._command.HasValue(context):
            commands.append(np.array(self._command.Eval(context), dtype=float))
            commands = commands[-(self._delay + 1) :]
        # The driver answers this cycle with the command of ``delay`` cycles ago (the oldest
        # held while fewer have arrived); no command yet: the guard holds the start pose.
        command = commands[0] if commands else None
        m.guard.step(command, usable=command is not None)
        m.axis, flags = controller_cycle(
            old.axis,
            m.guard.correction,
            self._q_start,
            self._guard_config.correction_window_rad,
            self._limits,
            self._cycle,
        )
        m.commands = commands
        m.q_measured = old.axis.q_actual.copy()  # AIPos of this cycle, as the <Rob> carries it
        m.q_next = m.axis.q_actual.copy()  # where the axes are one cycle on
        m.v_estimated = (m.q_measured - old.q_measured) / self._cycle
        m.t_cycle = context.get_time()
        m.window_clamps += int(flags.window)
        m.joint_limit_clamps += int(flags.joint_limit)
        m.speed_clamps += int(flags.speed)
        m.cycles += 1
        state.get_mutable_abstract_state(self._memory).set_value(m)


class RacketKinematics(LeafSystem):
    """``arm.joint_state`` (12) -> ``racket_pose`` (RigidTransform X_TR) and ``racket_velocity``
    ([w_TR; v_TR], 6), frame T, from the plant's kinematics (``racket_centre`` of racket.sdf).

    ``plant`` is a finalised MultibodyPlant whose world frame is T (the simulated plant's, not
    part of any diagram: it only serves kinematics and geometry); this system evaluates it in a
    scratch context of its own (a cache, not state: it is overwritten before every use).
    """

    def __init__(self, plant: MultibodyPlant, robot: ModelInstanceIndex, frame_R: Frame) -> None:
        super().__init__()
        self._plant, self._robot, self._frame_R = plant, robot, frame_R
        self._scratch = plant.CreateDefaultContext()
        start = plant.GetJointByName("joint_a1", robot).velocity_start()
        self._v = slice(start, start + 6)
        self._q = self.DeclareVectorInputPort("arm.joint_state", 12)
        self.DeclareAbstractOutputPort(
            "racket_pose", lambda: AbstractValue.Make(RigidTransform()), self._calc_pose
        )
        self.DeclareVectorOutputPort("racket_velocity", 6, self._calc_velocity)

    def _set(self, context: Context) -> np.ndarray:
        x = self._q.Eval(context)
        self._plant.SetPositions(self._scratch, self._robot, x[:6])
        return x

    def _calc_pose(self, context: Context, output) -> None:
        self._set(context)
        output.set_value(self._frame_R.CalcPoseInWorld(self._scratch))

    def _calc_velocity(self, context: Context, output: BasicVector) -> None:
        x = self._set(context)
        world = self._plant.world_frame()
        J = self._plant.CalcJacobianSpatialVelocity(
            self._scratch, JacobianWrtVariable.kV, self._frame_R, np.zeros(3), world, world
        )
        output.SetFromVector(J[:, self._v] @ x[6:12])


__all__ = ["SIM_LATENCY", "ArmMemory", "RacketKinematics", "SimulatedArm", "whole_cycles"]
