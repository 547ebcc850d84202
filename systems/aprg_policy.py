"""AprgPolicy: the APRG agent as a Drake system, evaluated when the hit prediction has changed.

Ports
- input ``hit_prediction`` (18): the layout of ``HitPredictorSystem``'s ``hit_state`` output,
  [valid, t_hit, p_TB (3), v_TB (3), w_B (3), sigma_t, std p (3), std v (3)] (SI, frame T).
- input ``goal`` (2): desired landing point (x_T, y_T), m.
- output ``stroke`` (10): the StrokePlanner's request, [p_TB at hit (3), v_TB at hit (3),
  alpha (rad), beta (rad), racket speed (m/s), t_hit (s)]; t_hit is NaN until a stroke exists.
  A state output: it changes only at the periodic update, so it adds no feedthrough.
- input ``stroke_executed`` (10, optional): the planner's committed stroke, whose executed
  action a re-aimed decision keeps (see below).
- output ``action`` (3): alpha, beta, speed of the current stroke (NaN before the first).
- input ``stroke_commit_time`` (1, optional): when the swing of the planner's committed stroke
  starts (s); with ``DecisionRule.commit_lead_s`` no decision is taken whose plan would start
  after it (see below).

At each periodic tick (``period``, the camera rate by default) the system compares the hit
prediction with the one it last acted on (kept in its state) and runs the agent (actor, then
APRG's post-optimisation) when the :class:`DecisionRule` says the new prediction is worth a new
decision. The default rule decides on every new, valid prediction. A real-time rule decides
only when the prediction has moved by more than its own uncertainty (a refinement within the
noise would only make the arm chase noise), not while the previous decision is still being
worked on (``min_interval_s``: the decision worker is one thread) and not in the last moments
before the hit (``stop_before_hit_s``: the arm is committed then). Shortly before the hit
(``hold_action_s``) a decision keeps the action in force and only re-aims it at the refined
hitting state: the arm is then deep in its swing, able to shift the racket by centimetres but
not to take up a new racket speed and face. With ``commit_lead_s`` (the time from a decision to
its plan taking over: the command latency and the decision delay), a ball's decisions also stop
once their plans would start after the committed stroke's swing has begun: half of the
re-aims of a swing under way were rejected in the closed loop (too late, or outside the RSI
window), and a rejected final decision leaves the arm on a stroke planned for an older
prediction. Where the planner had to lower the racket speed of a ball's stroke to reach the
hit in time (its nearest executable action), later decisions about that ball ask for at most
that speed.

Every decision is appended to the context's decision log (:class:`Decision`: time, the
prediction, the goal and the action), which the episode monitor reads to tell which prediction
the executed stroke came from; ``clear_decisions`` empties it between balls.

The agent itself is an abstract *parameter* of the context: ``set_agent(context, agent)`` swaps
in new weights between strokes, as the learner does after training. With ``explore`` the warm-up
and exploration noise of the agent are drawn from ``default_rng((seed, ball))``, the balls
counted in the context's state (a ball is the decisions between two ``clear_decisions``): every
decision about one ball uses the same draws, so a refined prediction refines the same
exploratory stroke instead of drawing a new one, which would make the arm chase random actions.
With a ``meter`` (``ttdrake.systems.cpu_meter.CpuMeter``), the thread CPU time of every tick's
check and of every decision is recorded.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, LeafSystem, State

from ttdrake.learning.aprg import AprgAgent

HIT_PREDICTION_SIZE = 18
STROKE_SIZE = 10


@dataclass(frozen=True)
class DecisionRule:
    """When a new hit prediction runs the agent (s, m, m/s)."""

    #: re-decide only when some component of the prediction (hit time, hit position, hit
    #: velocity) moved by more than this many of its standard deviations (0: on any change)
    change_sigma: float = 0.0
    min_interval_s: float = 0.0  #: no new decision sooner than this after the last one (s)
    stop_before_hit_s: float = 0.0  #: no new decision this close to the predicted hit (s)
    #: this close to the hit a new decision keeps the action in force and only re-aims it at the
    #: refined hitting state (s): the arm is deep in its swing and can still shift the racket by
    #: centimetres, not change its speed and face (0: always run the agent)
    hold_action_s: float = 0.0
    #: floors of the standard deviations in the change test (s, m, m/s): a converged
    #: prediction's tiny sigma must not turn every rounding change into a decision
    sigma_floor: tuple[float, float, float] = (5e-4, 1e-3, 0.01)
    #: from a decision to its plan taking over (s): no decision whose plan would start at or
    #: after the committed stroke's swing start (``stroke_commit_time``); None: no such stop
    commit_lead_s: float | None = None
    #: a later decision about a ball changes the action in force by at most this much per
    #: component (alpha rad, beta rad, speed m/s): the arm is on its way to that stroke's hit
    #: configuration, and a far action needs another (None: any change)
    max_action_change: tuple[float, float, float] | None = None
    #: with a value, re-decide when the hit time, some hit position or velocity component moved
    #: by more than these (s, m, m/s) instead of ``change_sigma`` of its std: a moved estimate
    #: is information, not noise, once the filter is honest about its uncertainty (its std of
    #: 2-8 cm half a second before the hit would hold back any refinement); what matters is
    #: whether the move changes the stroke
    change_threshold: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        for name in ("change_sigma", "min_interval_s", "stop_before_hit_s", "hold_action_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"DecisionRule.{name} must be finite and >= 0, got {value!r}")
        lead = self.commit_lead_s
        if lead is not None and not (math.isfinite(lead) and lead >= 0.0):
            raise ValueError(f"DecisionRule.commit_lead_s must be None or >= 0, got {lead!r}")

    def committed(self, t: float, commit_time: float, first_decision_t: float) -> bool:
        """Whether a decision at ``t`` (s) would come too late for the ball's committed stroke,
        whose swing starts at ``commit_time`` (s; NaN: none), planned after the ball's first
        decision at ``first_decision_t`` (s; an earlier commit time is an earlier ball's)."""
        if self.commit_lead_s is None or not math.isfinite(commit_time):
            return False
        if commit_time <= first_decision_t:
            return False
        return t + self.commit_lead_s >= commit_time - 1e-9

    def worth_deciding(self, t: float, pred: np.ndarray, last: np.ndarray, t_last: float) -> bool:
        """Whether prediction ``pred`` (18) at time ``t`` (s) asks for a new decision, given the
        one acted on last (``last``, NaN before the first) and when that was (``t_last``)."""
        if pred[0] < 0.5 or np.array_equal(pred, last):
            return False
        if pred[1] - t < self.stop_before_hit_s:
            return False
        if not np.isfinite(last).all() or last[0] < 0.5:
            return True  # the first prediction of a ball
        if t - t_last < self.min_interval_s - 1e-9:
            return False
        # how far the hit time, position (3) and velocity (3) moved
        moved = np.abs(np.concatenate([[pred[1] - last[1]], pred[2:8] - last[2:8]]))
        if self.change_threshold is not None:
            tt, tp, tv = self.change_threshold
            return bool(np.any(moved > np.array([tt, tp, tp, tp, tv, tv, tv])))
        if self.change_sigma == 0.0:
            return True
        ft, fp, fv = self.sigma_floor
        sigma = np.concatenate(
            [[max(pred[11], ft)], np.maximum(pred[12:15], fp), np.maximum(pred[15:18], fv)]
        )
        return bool(np.any(moved / sigma > self.change_sigma))


@dataclass(frozen=True)
class Decision:
    """One run of the agent (SI units, frame T)."""

    t: float  #: when it ran (s)
    prediction: np.ndarray  #: the hit prediction it acted on (18)
    goal: np.ndarray  #: (2,) m
    action: np.ndarray  #: (3,) alpha rad, beta rad, speed m/s
    cpu_s: float  #: thread CPU time of the decision (s)

    def __deepcopy__(self, memo) -> Decision:
        return self  # immutable once made: Drake's state copies may share it

    @property
    def hit_state(self) -> np.ndarray:
        """The predicted hitting state the action was chosen for (9)."""
        return self.prediction[2:11]

    @property
    def stroke(self) -> np.ndarray:
        """The stroke request it produced (10)."""
        return np.concatenate([self.prediction[2:8], self.action, [self.prediction[1]]])


class AprgPolicy(LeafSystem):
    """See the module docstring."""

    def __init__(
        self,
        agent: AprgAgent,
        period: float = 1.0 / 150.0,
        explore: bool = False,
        seed: int = 0,
        rule: DecisionRule | None = None,
        meter=None,
    ) -> None:
        super().__init__()
        if not (np.isfinite(period) and period > 0.0):
            raise ValueError(f"AprgPolicy period must be > 0, got {period!r}")
        self._explore = bool(explore)
        self._seed = int(seed)
        self._rule = rule or DecisionRule()
        self._meter = meter
        self._prediction = self.DeclareVectorInputPort("hit_prediction", HIT_PREDICTION_SIZE)
        self._goal = self.DeclareVectorInputPort("goal", 2)
        self._executed = self.DeclareVectorInputPort("stroke_executed", STROKE_SIZE)
        self._commit = self.DeclareVectorInputPort("stroke_commit_time", 1)
        self._agent_index = self.DeclareAbstractParameter(AbstractValue.Make(agent))
        # State: [last prediction acted on (18), stroke (10), action (3), balls decided on (1),
        # t of the last decision (1), evaluations (1)].
        x0 = np.full(HIT_PREDICTION_SIZE + STROKE_SIZE + 6, np.nan)
        x0[-3] = x0[-1] = 0.0
        self._x = self.DeclareDiscreteState(x0)
        self._log = self.DeclareAbstractState(AbstractValue.Make(()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)
        s0 = HIT_PREDICTION_SIZE
        self.DeclareVectorOutputPort(
            "stroke",
            STROKE_SIZE,
            lambda c, out: out.SetFromVector(self._state(c)[s0 : s0 + STROKE_SIZE]),
            prerequisites_of_calc={self.xd_ticket()},
        )
        self.DeclareVectorOutputPort(
            "action",
            3,
            lambda c, out: out.SetFromVector(
                self._state(c)[s0 + STROKE_SIZE : s0 + STROKE_SIZE + 3]
            ),
            prerequisites_of_calc={self.xd_ticket()},
        )

    @property
    def rule(self) -> DecisionRule:
        return self._rule

    def _state(self, context: Context) -> np.ndarray:
        return context.get_discrete_state(self._x).get_value()

    def agent(self, context: Context) -> AprgAgent:
        return context.get_abstract_parameter(self._agent_index).get_value()

    def set_agent(self, context: Context, agent: AprgAgent) -> None:
        """Use ``agent``'s weights from the next new hit prediction on (between strokes)."""
        context.get_mutable_abstract_parameter(self._agent_index).set_value(agent)

    def evaluations(self, context: Context) -> int:
        """How many times the agent has been run in this context."""
        return int(self._state(context)[-1])

    def decisions(self, context: Context) -> tuple[Decision, ...]:
        """The decisions since the last ``clear_decisions``, oldest first."""
        return context.get_abstract_state(self._log).get_value()

    def _executed_for_ball(self, context: Context, last: Decision) -> np.ndarray | None:
        """The planner's committed stroke (10) where it is for the ball of decision ``last``
        (its hit time within 0.1 s), else None."""
        if not self._executed.HasValue(context):
            return None
        x = np.asarray(self._executed.Eval(context), dtype=float)
        if np.all(np.isfinite(x)) and abs(x[9] - last.prediction[1]) < 0.1:
            return x
        return None

    def _action_in_force(self, context: Context, last: Decision) -> np.ndarray:
        """The action of the stroke the arm is executing: the planner's (it may have re-planned
        the request at the nearest executable action) where it is for this ball, else the
        last decision's."""
        x = self._executed_for_ball(context, last)
        return x[6:9].copy() if x is not None else last.action.copy()

    def _within_reach(self, context: Context, last: Decision, action: np.ndarray) -> np.ndarray:
        """``action`` with its racket speed capped at the speed the planner could execute for
        this ball, where it had to lower the speed it was asked for (the arm cannot reach the
        hit in time faster): a refinement then asks for a stroke the arm can make instead of
        another search for one."""
        x = self._executed_for_ball(context, last)
        if x is not None and x[8] < last.action[2] - 1e-9:
            action = np.array(action, dtype=float)
            action[2] = min(action[2], x[8])
        return action

    def clear_decisions(self, context: Context) -> None:
        """Empty the decision log (between balls)."""
        context.get_mutable_abstract_state(self._log).set_value(())

    def _update(self, context: Context, state: State) -> None:
        t0 = time.thread_time()
        t = context.get_time()
        x = self._state(context).copy()
        pred = np.asarray(self._prediction.Eval(context), dtype=float)
        s0 = HIT_PREDICTION_SIZE
        decide = self._rule.worth_deciding(t, pred, x[:s0], x[-2])
        log = context.get_abstract_state(self._log).get_value()
        if decide and log and self._commit.HasValue(context):
            commit = float(self._commit.Eval(context)[0])
            decide = not self._rule.committed(t, commit, log[0].t)
        if decide and not np.isfinite(pred).all():
            raise ValueError("AprgPolicy: the hit prediction has a non-finite entry")
        if self._meter is not None:
            self._meter.add("policy_check", t, time.thread_time() - t0)
        if not decide:
            return
        t1 = time.thread_time()
        goal = np.asarray(self._goal.Eval(context), dtype=float)
        t_hit, hit_state = pred[1], pred[2:11]
        agent = self.agent(context)
        if log and t_hit - t < self._rule.hold_action_s:
            action = self._action_in_force(context, log[-1])  # re-aim the stroke in force
        elif self._explore:
            # The same draws for every decision about this ball: a generator seeded by (seed,
            # ball), the ball counted at its first decision.
            rng = np.random.default_rng((self._seed, int(x[-3]) + (0 if log else 1)))
            action = agent.act(hit_state, goal, explore=True, rng=rng)
        else:
            action = agent.act(hit_state, goal, explore=False)
        if log:
            limit = self._rule.max_action_change
            if limit is not None:
                force = self._action_in_force(context, log[-1])
                action = force + np.clip(action - force, -np.asarray(limit), np.asarray(limit))
            action = self._within_reach(context, log[-1], action)
        cpu = time.thread_time() - t1
        if self._meter is not None:
            self._meter.add("policy_act", t, cpu)
        x[:s0] = pred
        x[s0 : s0 + 6] = hit_state[:6]
        x[s0 + 6 : s0 + 9] = action
        x[s0 + 9] = t_hit
        x[s0 + STROKE_SIZE : s0 + STROKE_SIZE + 3] = action
        x[-3] += 0.0 if log else 1.0  # balls decided on
        x[-2] = t
        x[-1] += 1.0
        state.get_mutable_discrete_state(self._x).SetFromVector(x)
        decision = Decision(t, pred.copy(), goal.copy(), np.array(action, dtype=float), cpu)
        state.get_mutable_abstract_state(self._log).set_value((*log, decision))


__all__ = ["AprgPolicy", "Decision", "DecisionRule", "HIT_PREDICTION_SIZE", "STROKE_SIZE"]
