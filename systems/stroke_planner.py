"""StrokePlanner: the LeafSystem that turns stroke requests into 4 ms joint commands.

Ports:

- input ``stroke`` (vector, 10): [p_TBall (m, 3), v_TBall (m/s, 3), alpha (rad), beta (rad),
  racket speed (m/s), t_hit (s, simulator clock)], see ``StrokeRequest.as_vector``. A NaN hit
  time means "no stroke". A new value (the policy's first request, or a refined hit
  prediction) is planned at the next 4 ms tick from the arm's commanded state.
- input ``arm.position_measured`` (vector, 6, rad): used as the start when nothing is planned
  (the arm is then at rest, holding its last command).
- output ``arm.position_commanded`` (vector, 6, rad): the joint command, a state output (no
  feedthrough), updated every ``CONTROL_PERIOD`` = 4 ms.

Timing. The command written at tick t is held until the next tick, t + T (T = the control
period), where the plant samples it (another discrete system reads the value from before its
own update); the axes reach a sampled command ``command_latency_s`` = L later
(``ttdrake.hardware.latency.LatencyConfig.command_latency_s``: the RSI driver's command delay,
the controller's next-cycle set point, its servo lag). So at tick t the planner outputs the
trajectory at t + T + L, and the axes follow the planned trajectory on the diagram clock: the
racket is at the hit pose at the requested hit time. The commands up to t + L are already on
their way, so a new plan starts at t + L from the current trajectory's state there (the
commanded state when the new command takes effect). L = 0 (the default) is an ideal plant that
is at a command when it samples it.

State, all in the context: discrete q_cmd (6); abstract: the last request vector seen, the
current ``JointTrajectory`` (or None), the last hit configuration (IK warm start), and the
last rejection reason (for monitoring). A rejected request leaves the current trajectory (or
the held pose) in place, so the arm stays safe.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, LeafSystem, State

from ttdrake.kinematics.planner import (
    CONTROL_PERIOD,
    STROKE_VECTOR_SIZE,
    PlannerConfig,
    StrokePlanner,
    StrokeRequest,
)
from ttdrake.kinematics.robot import NUM_JOINTS, Q_READY
from ttdrake.kinematics.trajectory import JointState, JointTrajectory


@dataclass
class PlannerMemory:
    """The StrokePlanner's abstract state (one value in the context)."""

    last_request: np.ndarray | None = None  # the stroke input last planned
    trajectory: JointTrajectory | None = None
    q_hit: np.ndarray | None = None  # rad, warm start for the next IK
    last_reason: str = ""  # "" after a feasible plan, else why the last request was rejected
    plans: int = 0  # feasible plans made
    rejections: int = 0


class StrokePlannerSystem(LeafSystem):
    """Discrete (4 ms) stroke planner around ``ttdrake.kinematics.planner.StrokePlanner``."""

    def __init__(
        self,
        planner: StrokePlanner | None = None,
        config: PlannerConfig | None = None,
        q_initial: np.ndarray = Q_READY,
        command_latency_s: float = 0.0,
    ) -> None:
        super().__init__()
        if not (np.isfinite(command_latency_s) and command_latency_s >= 0.0):
            raise ValueError(
                f"command_latency_s must be finite and >= 0 s, got {command_latency_s}"
            )
        self._planner = planner if planner is not None else StrokePlanner(config=config)
        self._period = self._planner.config.control_period
        self._latency = float(command_latency_s)
        self._stroke = self.DeclareVectorInputPort("stroke", STROKE_VECTOR_SIZE)
        self._q_measured = self.DeclareVectorInputPort("arm.position_measured", NUM_JOINTS)
        self._q_cmd = self.DeclareDiscreteState(BasicVector(np.asarray(q_initial, float)))
        self._memory = self.DeclareAbstractState(AbstractValue.Make(PlannerMemory()))
        self.DeclareStateOutputPort("arm.position_commanded", self._q_cmd)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, 0.0, self._update)

    @property
    def planner(self) -> StrokePlanner:
        return self._planner

    @property
    def command_latency_s(self) -> float:
        """From the plant sampling a command to the axes being there (s)."""
        return self._latency

    def memory(self, context: Context) -> PlannerMemory:
        """The planner's abstract state in ``context`` (read-only use)."""
        return context.get_abstract_state(int(self._memory)).get_value()

    def _update(self, context: Context, state: State) -> None:
        t = context.get_time()
        old: PlannerMemory = context.get_abstract_state(int(self._memory)).get_value()
        memory = PlannerMemory(**vars(old))
        x = self._stroke.Eval(context) if self._stroke.HasValue(context) else None
        if (
            x is not None
            and np.isfinite(x[9])
            and (memory.last_request is None or not np.array_equal(x, memory.last_request))
        ):
            memory.last_request = np.array(x, copy=True)
            t_start = t + self._latency  # the commands before it are already sent
            if memory.trajectory is not None:
                start = memory.trajectory.sample(t_start)
            else:
                start = JointState(np.asarray(self._q_measured.Eval(context), float))
            plan = self._planner.plan(StrokeRequest.from_vector(x), start, t_start, memory.q_hit)
            if plan.feasible:
                memory.trajectory = plan.trajectory
                memory.q_hit = plan.q_hit
                memory.last_reason = ""
                memory.plans += 1
            else:
                memory.last_reason = plan.reason
                memory.rejections += 1
        q_cmd = context.get_discrete_state(int(self._q_cmd)).get_value()
        if memory.trajectory is not None:
            q_cmd = memory.trajectory.sample(t + self._period + self._latency).q
        state.get_mutable_discrete_state(int(self._q_cmd)).set_value(q_cmd)
        state.get_mutable_abstract_state(int(self._memory)).set_value(memory)


__all__ = ["CONTROL_PERIOD", "PlannerMemory", "StrokePlannerSystem"]
