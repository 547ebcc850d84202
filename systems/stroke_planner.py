"""StrokePlanner: the LeafSystem that turns stroke requests into 4 ms joint commands.

Ports:

- input ``stroke`` (vector, 10): [p_TB (m, 3), v_TB (m/s, 3), alpha (rad), beta (rad),
  racket speed (m/s), t_hit (s, simulator clock)], see ``StrokeRequest.as_vector``. A NaN hit
  time means "no stroke". A new value (the policy's first request, or a refined hit
  prediction) is planned at the next 4 ms tick from the arm's commanded state.
- input ``arm.position_measured`` (vector, 6, rad): used as the start when nothing is planned
  (the arm is then at rest, holding its last command).
- output ``arm.position_commanded`` (vector, 6, rad): the joint command, a state output (no
  feedthrough), updated every ``CONTROL_PERIOD`` = 4 ms.
- output ``stroke_executed`` (vector, 10): the request of the plan committed last, with the
  action it executes (the nearest executable one where the request was re-planned); NaN before
  the first plan. A state output, for the policy to re-aim the stroke in force.
- output ``stroke_commit_time`` (vector, 1, s): when the swing of the plan committed last
  starts: its ``t_swing`` for a wind-up, else its hit time less the swing time the hit would
  need (``planner_swing_time``). From then on the stroke is committed: a re-plan would have to
  change a swing under way, which the arm can rarely do in the time left (the closed loop's
  late re-aims were rejected as too late or left the RSI window), so the policy takes no new
  decision whose plan would start after it. NaN before the first plan. A state output.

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

Decision time. On the robot, choosing the action (APRG's post-optimisation) and planning take
tens of milliseconds, longer than a camera frame: they run in a decision worker beside the
frame loop, and a decision takes effect only once it is done. ``decision_delay_s`` = D is that
budget: a plan made at tick t starts at t + L + D (the arm follows the previous plan until then),
so the simulation acts on a prediction exactly as late as the robot would, whatever this
machine's speed. Benchmarks compare the measured CPU time of each decision with D.

Rejections. With ``fallback``, a request the planner rejects is re-planned at the nearest
action it accepts (``ttdrake.kinematics.executable.nearest_executable``: mostly a lower racket
speed); the executed action is recorded. Without, a rejected request leaves the current
trajectory (or the held pose) in place, so the arm stays safe.

State, all in the context: discrete q_cmd (6); abstract: :class:`PlannerMemory` with the last
request seen, the current ``JointTrajectory`` (or None), a plan waiting for its start, the last
hit configuration (IK warm start), the last rejection reason, and one :class:`PlanRecord` per
request since ``clear_records`` (for the episode monitor).
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field, replace

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, LeafSystem, State

from ttdrake.kinematics.planner import (
    CONTROL_PERIOD,
    STROKE_VECTOR_SIZE,
    PlannerConfig,
    StrokePlan,
    StrokePlanner,
    StrokeRequest,
)
from ttdrake.kinematics.robot import NUM_JOINTS, Q_READY
from ttdrake.kinematics.trajectory import JointState, JointTrajectory
from ttdrake.kinematics.wind_up import planner_swing_time

#: (full plans, hit screens) a fallback search may spend: about 40 ms when it finds nothing (a
#: late refinement the arm can no longer make), well within the decision's budget when it does
FALLBACK_BUDGET = (3, 12)


@dataclass(frozen=True)
class PlanRecord:
    """What became of one stroke request (SI units)."""

    t: float  #: the tick that planned it (s)
    request: np.ndarray  #: the stroke input (10)
    feasible: bool  #: a plan was committed
    reason: str  #: why no plan was committed ("" when one was)
    executed_action: np.ndarray  #: the action of the committed plan (3); NaN if rejected
    t_start: float  #: when the committed plan takes over (s)
    t_hit: float  #: the planned hit time (s)
    fallback: bool  #: committed at a nearest executable action, not the one asked for
    cpu_s: float  #: thread CPU time of the planning (s)
    plan: StrokePlan | None = field(default=None, repr=False)  #: the committed plan

    def __deepcopy__(self, memo) -> PlanRecord:
        return self  # immutable once made: Drake's state copies may share it


@dataclass
class PlannerMemory:
    """The StrokePlanner's abstract state (one value in the context)."""

    last_request: np.ndarray | None = None  # the stroke input last planned
    trajectory: JointTrajectory | None = None
    pending: tuple[float, JointTrajectory] | None = None  # (t_start, plan) not yet in force
    q_hit: np.ndarray | None = None  # rad, warm start for the next IK
    last_reason: str = ""  # "" after a feasible plan, else why the last request was rejected
    commit_time: float = float("nan")  # s, the swing start of the plan committed last
    plans: int = 0  # feasible plans made
    rejections: int = 0
    records: tuple[PlanRecord, ...] = ()  # since the last clear_records

    def __deepcopy__(self, memo) -> PlannerMemory:
        # Drake copies abstract state before every update. Every field is replaced, never
        # changed in place (trajectories and records are immutable values), so a shallow copy
        # is a faithful one, and it keeps the 4 ms tick from copying every plan ever made.
        return copy.copy(self)


class StrokePlannerSystem(LeafSystem):
    """Discrete (4 ms) stroke planner around ``ttdrake.kinematics.planner.StrokePlanner``."""

    def __init__(
        self,
        planner: StrokePlanner | None = None,
        config: PlannerConfig | None = None,
        q_initial: np.ndarray | None = None,
        command_latency_s: float = 0.0,
        decision_delay_s: float = 0.0,
        fallback: bool = False,
        meter=None,
    ) -> None:
        super().__init__()
        for name, value in (
            ("command_latency_s", command_latency_s),
            ("decision_delay_s", decision_delay_s),
        ):
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0 s, got {value}")
        self._planner = planner if planner is not None else StrokePlanner(config=config)
        self._period = self._planner.config.control_period
        self._latency = float(command_latency_s)
        self._decision = float(decision_delay_s)
        self._fallback = bool(fallback)
        self._meter = meter
        self._stroke = self.DeclareVectorInputPort("stroke", STROKE_VECTOR_SIZE)
        self._q_measured = self.DeclareVectorInputPort("arm.position_measured", NUM_JOINTS)
        q_initial = Q_READY if q_initial is None else q_initial
        self._q_cmd = self.DeclareDiscreteState(BasicVector(np.asarray(q_initial, float)))
        self._memory = self.DeclareAbstractState(AbstractValue.Make(PlannerMemory()))
        self.DeclareStateOutputPort("arm.position_commanded", self._q_cmd)
        self.DeclareVectorOutputPort(
            "stroke_executed",
            STROKE_VECTOR_SIZE,
            self._calc_executed,
            prerequisites_of_calc={self.abstract_state_ticket(self._memory)},
        )
        self.DeclareVectorOutputPort(
            "stroke_commit_time",
            1,
            lambda c, out: out.SetFromVector([self.memory(c).commit_time]),
            prerequisites_of_calc={self.abstract_state_ticket(self._memory)},
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, 0.0, self._update)

    @property
    def planner(self) -> StrokePlanner:
        return self._planner

    @property
    def command_latency_s(self) -> float:
        """From the plant sampling a command to the axes being there (s)."""
        return self._latency

    @property
    def decision_delay_s(self) -> float:
        """From a new request to its plan taking over (s), the decision worker's budget."""
        return self._decision

    def memory(self, context: Context) -> PlannerMemory:
        """The planner's abstract state in ``context`` (read-only use)."""
        return context.get_abstract_state(int(self._memory)).get_value()

    def _calc_executed(self, context: Context, output: BasicVector) -> None:
        committed = [r for r in self.memory(context).records if r.feasible]
        if not committed:
            output.SetFromVector(np.full(STROKE_VECTOR_SIZE, np.nan))
            return
        x = committed[-1].request.copy()
        x[6:9] = committed[-1].executed_action
        output.SetFromVector(x)

    def clear_records(self, context: Context) -> None:
        """Forget the plan records (between balls); the trajectory in force stays."""
        memory = replace(self.memory(context), records=())
        context.get_mutable_abstract_state(int(self._memory)).set_value(memory)

    def _commit_time(self, plan: StrokePlan) -> float:
        """When the swing of a feasible ``plan`` starts (s, the clock): see the port."""
        if plan.q_wind is not None:
            return float(plan.t_swing)
        swing_s = planner_swing_time(self._planner, plan.qd_hit)
        return float(plan.t_hit - swing_s / self._planner.config.time_scale)

    def _plan(self, request: StrokeRequest, start: JointState, t_start: float, q_guess):
        if self._fallback:
            from ttdrake.kinematics.executable import search_executable

            plans, screens = FALLBACK_BUDGET
            return search_executable(
                self._planner, request, start, t_start, q_guess, plans, screens
            ).plan
        return self._planner.plan(request, start, t_start, q_guess)

    def _update(self, context: Context, state: State) -> None:
        t = context.get_time()
        memory = replace(self.memory(context))
        ahead = t + self._period + self._latency  # the time the command written now acts
        if memory.pending is not None and ahead >= memory.pending[0] - 1e-9:
            memory.trajectory = memory.pending[1]
            memory.pending = None
        x = self._stroke.Eval(context) if self._stroke.HasValue(context) else None
        if (
            x is not None
            and np.isfinite(x[9])
            and (memory.last_request is None or not np.array_equal(x, memory.last_request))
        ):
            memory.last_request = np.array(x, copy=True)
            self._plan_request(context, memory, x, t)
        q_cmd = context.get_discrete_state(int(self._q_cmd)).get_value()
        if memory.trajectory is not None:
            q_cmd = memory.trajectory.sample(ahead).q
        state.get_mutable_discrete_state(int(self._q_cmd)).set_value(q_cmd)
        state.get_mutable_abstract_state(int(self._memory)).set_value(memory)

    def _plan_request(self, context: Context, memory: PlannerMemory, x: np.ndarray, t: float):
        cpu0 = time.thread_time()
        t_start = t + self._latency + self._decision  # the commands before it are decided
        base = memory.pending[1] if memory.pending is not None else memory.trajectory
        if base is not None:
            start = base.sample(t_start)
        else:
            start = JointState(np.asarray(self._q_measured.Eval(context), float))
        request = StrokeRequest.from_vector(x)
        plan = self._plan(request, start, t_start, memory.q_hit)
        cpu = time.thread_time() - cpu0
        if self._meter is not None:
            self._meter.add("planner", t, cpu)
        executed = np.asarray(plan.request.action, dtype=float)
        fallback = plan.feasible and not np.allclose(executed, request.action, atol=1e-12)
        if plan.feasible:
            if self._decision > 0.0:
                memory.pending = (t_start, plan.trajectory)
            else:
                memory.trajectory = plan.trajectory
                memory.pending = None
            memory.q_hit = plan.q_hit
            memory.commit_time = self._commit_time(plan)
            memory.last_reason = ""
            memory.plans += 1
        else:
            memory.last_reason = plan.reason
            memory.rejections += 1
        memory.records = (
            *memory.records,
            PlanRecord(
                t=t,
                request=np.array(x, copy=True),
                feasible=plan.feasible,
                reason=plan.reason,
                executed_action=executed if plan.feasible else np.full(3, np.nan),
                t_start=t_start,
                t_hit=float(request.t_hit),
                fallback=fallback,
                cpu_s=cpu,
                plan=plan if plan.feasible else None,
            ),
        )


__all__ = ["CONTROL_PERIOD", "PlanRecord", "PlannerMemory", "StrokePlannerSystem"]
