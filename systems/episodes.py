"""The episode loop: one ball at a time through the closed-loop diagram, learning between balls.

``run_episodes(loop, agent, balls, n)`` runs, for each ball, on either plant:

1. a new ball: the goal is set, the monitor's logs are cleared and (simulated plant) the ball is
   launched; on hardware it comes from the machine, the opponent or a replayed video;
2. the diagram runs: the cameras see the ball, perception predicts the hit, the policy decides
   (early, then refined), the planner plans, the arm swings, the racket meets the ball (or not);
3. the monitor (:func:`monitor`) follows the returned ball to its landing and writes an
   :class:`EpisodeResult`: the hit state the executed stroke was planned for (the prediction of
   its decision), the executed action, the goal, the reward parameters (landing point, h), the
   outcome flags, whether the planner accepted the final prediction's stroke or why not, the
   racket's tracking error at the hit and the CPU the controller spent;
4. between balls the agent learns: ``observe`` (the prediction the stroke used, the executed
   action, the reward parameters), ``train``, and the policy gets the new weights
   (``AprgPolicy.set_agent``), as on the robot.

Reward parameters come from ``reward_source``: "truth" (the default in simulation: the true
ball, flown on with the world's physics from 30 ms after the contact, exactly as the one-step
environment scores a stroke) or "tracker" (the paper's way and the only one on hardware: the
tracker's estimate of the returned ball before its first bounce, flown to its landing with the
controller's own model; a return the tracker did not pick up before it bounced is not scored
and not learnt from). In simulation both are computed and their distance reported. The goal
error of the benchmark is always the true one.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from ttdrake.learning.aprg import AprgAgent
from ttdrake.learning.reward import finite_landing, goal_error
from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.stroke import return_outcome
from ttdrake.physics.table import HIT_PLANE_X
from ttdrake.systems.closed_loop import BallDraw, BallSource, ClosedLoop

#: stages of the frame loop (per camera frame) and of a decision, as the CpuMeter names them
FRAME_STAGES = ("detector", "triangulator", "estimator", "hit_predictor", "policy_check")
DECISION_STAGES = ("policy_act", "planner")
AFTER_CONTACT_S = 0.03  # s, the true ball is scored from this long after the contact
NAN3 = (float("nan"),) * 3


@dataclass
class EpisodeResult:
    """One ball through the closed loop (SI units; JSON-friendly)."""

    index: int
    goal: list[float]
    t_launch: float  #: s, diagram clock
    decisions: int = 0  #: times the policy ran for this ball
    plans: int = 0  #: stroke requests planned (feasible or not)
    stroked: bool = False  #: a plan was in force at the hit
    accepted: bool = False  #: the final decision's stroke was planned (not rejected)
    fallback: bool = False  #: ... at the nearest executable action rather than as asked
    reason: str = ""  #: why the final decision's stroke was rejected ("" if it was not)
    observed_state: list[float] = field(default_factory=lambda: [float("nan")] * 9)
    requested_action: list[float] = field(default_factory=lambda: list(NAN3))
    executed_action: list[float] = field(default_factory=lambda: list(NAN3))
    t_hit_planned: float = float("nan")
    first_plan_lead_s: float = float("nan")  #: s from the first committed plan's start to its hit
    hit: bool = False  #: the racket met the ball (truth; on hardware: the tracker saw a return)
    returned: bool = False  #: landed on the opponent's half
    landing: list[float] = field(default_factory=lambda: [float("nan")] * 2)  #: truth
    height: float = float("nan")  #: h (truth)
    goal_error: float = float("nan")  #: m, truth, misses with their crossing (benchmark)
    landing_estimate: list[float] = field(default_factory=lambda: [float("nan")] * 2)
    height_estimate: float = float("nan")
    landing_estimate_error: float = float("nan")  #: m, tracker vs truth
    reward_params: list[float] = field(default_factory=lambda: list(NAN3))  #: what was learnt
    learned: bool = False
    hit_prediction_error: float = float("nan")  #: m, the executed plan's hit point vs truth
    hit_time_error: float = float("nan")  #: s, its hit time vs the true crossing
    racket_tracking_error: float = float("nan")  #: m, the arm's racket vs the plan at the hit
    executed_collisions: int = 0  #: arm samples in collision (Drake's query on AIPos)
    controller_clamps: int = 0  #: cycles the simulated controller clamped a correction
    frame_cpu_ms: list[float] = field(default_factory=list)  #: per camera frame, to the hit
    decision_cpu_ms: list[float] = field(default_factory=list)  #: per decision, act + plan
    committed_decision_cpu_ms: list[float] = field(default_factory=list)  #: ... plan committed
    sim_s: float = float("nan")  #: s, launch to the landing of the return
    wall_s: float = float("nan")  #: s, the same span on the wall clock
    train_s: float = 0.0  #: s, observe + train + set_agent

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, record: dict) -> EpisodeResult:
        """Inverse of ``to_json`` (an episode log's line); ValueError on unknown fields."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(record) - names)
        if unknown:
            raise ValueError(f"not EpisodeResult fields: {unknown}")
        return cls(**record)


#: the fields measured on this machine's wall or thread clock: no two runs share them, so they
#: are left out wherever two runs' logs are compared (a resumed run against an uninterrupted one)
TIMING_FIELDS = (
    "frame_cpu_ms",
    "decision_cpu_ms",
    "committed_decision_cpu_ms",
    "wall_s",
    "train_s",
)


# ---------------------------------------------------------------------------------- monitor
def _log(log, context) -> tuple[np.ndarray, np.ndarray]:
    data = log.FindLog(context)
    return np.asarray(data.sample_times()), np.asarray(data.data()).T


def _contact(times: np.ndarray, truth: np.ndarray, t_from: float) -> int | None:
    """Index of the first true sample after the racket contact (v_x turned positive near the
    hitting plane), or None."""
    after = (times >= t_from) & (truth[:, 3] > 0.0) & (truth[:, 0] < HIT_PLANE_X + 0.4)
    idx = np.flatnonzero(after)
    return int(idx[0]) if idx.size else None


def _plane_crossing(times: np.ndarray, truth: np.ndarray) -> tuple[float, np.ndarray] | None:
    """The true ball where its centre first crosses the hitting plane towards the robot."""
    x = truth[:, 0]
    k = np.flatnonzero((x[:-1] > HIT_PLANE_X) & (x[1:] <= HIT_PLANE_X) & (truth[1:, 3] < 0.0))
    if k.size == 0:
        return None
    i = int(k[0])
    s = (x[i] - HIT_PLANE_X) / (x[i] - x[i + 1])
    return times[i] + s * (times[i + 1] - times[i]), truth[i] + s * (truth[i + 1] - truth[i])


def _estimated_return(
    loop: ClosedLoop, t_contact: float, x_contact: float, goal: np.ndarray
) -> tuple[np.ndarray, float] | None:
    """The tracker's landing point and h of the returned ball: its last estimate before its
    first bounce and before it is halfway to the goal, flown on with the controller's model."""
    times, est = _log(loop.estimate_log, loop.context)
    if est.size == 0:
        return None
    x_mid = 0.5 * (x_contact + goal[0])
    ok = (est[:, 0] > 0.5) & (est[:, 1] > t_contact + 0.05) & (est[:, 5] > 0.5)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return None
    # the first track of the return only (consecutive valid frames)
    gaps = np.flatnonzero(np.diff(idx) > 1)
    if gaps.size:
        idx = idx[: gaps[0] + 1]
    if est[idx[0], 4] < 0.12 and est[idx[0], 7] > 0.3:
        return None  # a track that starts low and rising: the ball has bounced already
    # the return's first flight: up to the first estimate that goes up after going down (a
    # bounce the tracker has seen)
    vz = est[idx, 7]
    up_again = np.flatnonzero((vz[1:] > 0.0) & (np.minimum.accumulate(vz)[:-1] < 0.0))
    if up_again.size:
        idx = idx[: up_again[0] + 1]
    idx = idx[est[idx, 2] < x_mid - 0.02]
    if idx.size == 0:
        return None
    z_max = float(est[idx, 4].max())
    out = return_outcome(
        est[idx[-1], 2:11], True, x_contact, goal[0], loop.controller.config.physics(), z_max
    )
    return out.landing_point[0], float(out.height[0])


def _truth_outcome(
    loop: ClosedLoop, draw: BallDraw, world: PhysicsConfig, t_from: float
) -> dict | None:
    """The true outcome of the ball, scored as the one-step environment scores a stroke."""
    times, truth = _log(loop.truth_log, loop.context)
    if truth.size == 0:
        return None
    k = _contact(times, truth, t_from)
    goal = draw.goal
    if k is not None:
        j = int(np.searchsorted(times, times[k] + AFTER_CONTACT_S))
        if j >= len(times):
            return None
        x_contact = float(truth[k - 1, 0])
        z_max = float(truth[k - 1 : j + 1, 2].max())
        out = return_outcome(truth[j], True, x_contact, goal[0], world, z_max)
        t_state, t_contact = times[j], times[k]
    else:  # a miss: the ball flew past the hitting plane
        behind = np.flatnonzero((times >= t_from) & (truth[:, 0] < HIT_PLANE_X - 0.05))
        if behind.size == 0:
            return None
        j = int(behind[0])
        out = return_outcome(truth[j], False, float("nan"), goal[0], world)
        t_state, t_contact, x_contact = times[j], float("nan"), float("nan")
    landing = out.landing_point[0]
    return {
        "hit": k is not None,
        "returned": bool(out.returned[0]),
        "landing": landing,
        "height": float(out.height[0]),
        "t_land": t_state + (out.landing_time[0] if np.isfinite(out.landing_time[0]) else 1.0),
        "t_contact": t_contact,
        "x_contact": x_contact,
        "crossing": _plane_crossing(times[:k], truth[:k]) if k is not None else None,
    }


def _executed(loop: ClosedLoop, result: EpisodeResult) -> object | None:
    """Fill the decision and plan fields; the record of the plan in force at the hit."""
    ctx = loop.context
    policy, planner = loop.controller.policy, loop.controller.planner
    decisions = policy.decisions(policy.GetMyContextFromRoot(ctx))
    records = planner.memory(planner.GetMyContextFromRoot(ctx)).records
    result.decisions, result.plans = len(decisions), len(records)
    act_cpu = {d.stroke.tobytes(): d.cpu_s for d in decisions}
    result.decision_cpu_ms = [
        1e3 * (r.cpu_s + act_cpu.get(r.request.tobytes(), 0.0)) for r in records
    ]
    result.committed_decision_cpu_ms = [
        c for c, r in zip(result.decision_cpu_ms, records, strict=True) if r.feasible
    ]
    if not decisions:
        result.reason = "no decision: the ball was never predicted"
        return None
    final = decisions[-1]
    final_records = [r for r in records if np.array_equal(r.request, final.stroke)]
    if final_records:
        result.accepted = final_records[-1].feasible
        result.fallback = final_records[-1].fallback
        result.reason = final_records[-1].reason
    else:
        result.reason = "the final decision was never planned"
    committed = [r for r in records if r.feasible]
    if not committed:
        return None
    record = committed[-1]
    result.first_plan_lead_s = float(committed[0].t_hit - committed[0].t_start)
    decision = next((d for d in decisions if np.array_equal(d.stroke, record.request)), final)
    result.stroked = True
    result.observed_state = decision.hit_state.tolist()
    result.requested_action = decision.action.tolist()
    result.executed_action = record.executed_action.tolist()
    result.t_hit_planned = record.t_hit
    return record


def _arm_checks(loop: ClosedLoop, result: EpisodeResult, record, model) -> None:
    """Racket tracking error at the hit and Drake's collision query on the executed motion."""
    times, q = _log(loop.arm_log, loop.context)
    if q.size == 0:
        return
    # A logger publishes before the updates of its own time: its sample at t is the arm
    # measured at the cycle before.
    times = times - loop.control_period_s
    if record is not None and record.plan is not None and model is not None:
        t_hit = record.plan.t_hit
        q_hit = np.array([np.interp(t_hit, times, q[:, j]) for j in range(6)])
        p_plan = record.plan.target.X_TR.translation()
        result.racket_tracking_error = float(
            np.linalg.norm(model.X_TR(q_hit).translation() - p_plan)
        )
    if model is not None:
        mid = 0.5 * (q[1:] + q[:-1])
        samples = np.vstack([q, mid])
        result.executed_collisions = int(sum(model.has_collisions(s) for s in samples))


def monitor(loop: ClosedLoop, draw: BallDraw, result: EpisodeResult, model, t_hit_guess: float):
    """Everything :class:`EpisodeResult` says about the ball just played (see module doc)."""
    record = _executed(loop, result)
    truth = None
    if loop.truth_log is not None and loop.sim is not None:
        truth = _truth_outcome(loop, draw, loop.sim.config.physics(), result.t_launch)
    if truth is not None:
        result.hit, result.returned = truth["hit"], truth["returned"]
        result.landing = truth["landing"].tolist()
        result.height = truth["height"]
        result.goal_error = float(goal_error(truth["landing"], draw.goal))
        crossing = truth["crossing"]
        if draw.hit_state is not None:  # the scenario's own flight to the plane: exact
            crossing = (result.t_launch + draw.hit_time, draw.hit_state)
        if crossing is not None and record is not None:
            t_cross, s_cross = crossing
            result.hit_prediction_error = float(
                np.linalg.norm(np.asarray(result.observed_state[:3]) - s_cross[:3])
            )
            result.hit_time_error = float(record.t_hit - t_cross)
    t_contact = truth["t_contact"] if truth is not None and truth["hit"] else t_hit_guess
    x_contact = truth["x_contact"] if truth is not None and truth["hit"] else HIT_PLANE_X
    if np.isfinite(t_contact):
        estimate = _estimated_return(loop, t_contact, x_contact, draw.goal)
        if estimate is not None:
            result.landing_estimate = estimate[0].tolist()
            result.height_estimate = estimate[1]
            if truth is not None:
                result.landing_estimate_error = float(
                    np.linalg.norm(estimate[0] - truth["landing"])
                )
            if truth is None:
                result.hit = True
    if loop.sim is not None:
        arm = loop.sim.arm.memory(loop.sim.arm.GetMyContextFromRoot(loop.context))
        result.controller_clamps = arm.controller_clamps
    _arm_checks(loop, result, record, model)
    return record, truth


# ------------------------------------------------------------------------------ the loop
def _frame_cpu(loop: ClosedLoop, result: EpisodeResult, t_end: float) -> None:
    times, est = _log(loop.estimate_log, loop.context)
    valid = np.flatnonzero(est[:, 0] > 0.5) if est.size else np.zeros(0, int)
    if valid.size == 0 or not np.isfinite(t_end):
        return
    period = 1.0 / loop.rig.left.rate_hz
    edges = np.arange(times[valid[0]], t_end + 1e-9, period)
    if edges.size >= 2:
        result.frame_cpu_ms = (1e3 * loop.meter.per_bin(FRAME_STAGES, edges)).tolist()


def run_episode(
    loop: ClosedLoop,
    agent: AprgAgent,
    draw: BallDraw,
    learn: bool = True,
    reward_source: str | None = None,
    model=None,
    max_flight_s: float = 3.0,
) -> EpisodeResult:
    """Play one ball (see the module docstring) and learn from it. ``reward_source`` None:
    "truth" where the plant has a ground truth (simulation), else "tracker"."""
    if reward_source is None:
        reward_source = "truth" if loop.truth_log is not None else "tracker"
    if reward_source not in ("tracker", "truth"):
        raise ValueError(f"reward_source must be 'tracker' or 'truth', got {reward_source!r}")
    ctx = loop.context
    loop.clear_logs()
    loop.controller.set_goal(ctx, draw.goal)
    t0, wall0 = ctx.get_time(), time.perf_counter()
    result = EpisodeResult(index=draw.index, goal=draw.goal.tolist(), t_launch=t0)
    if loop.sim is not None and draw.start is not None:
        loop.sim.launch(ctx, draw.start)
    t_hit = t0 + draw.hit_time if np.isfinite(draw.hit_time) else t0 + max_flight_s
    loop.simulator.AdvanceTo(t_hit + 0.05)
    truth_first = None
    if loop.truth_log is not None and loop.sim is not None:
        truth_first = _truth_outcome(loop, draw, loop.sim.config.physics(), t0)
    t_land = truth_first["t_land"] if truth_first is not None else t_hit + 0.8
    t_end = min(max(t_land, t_hit + 0.1), t_hit + max_flight_s) + 0.02
    loop.simulator.AdvanceTo(t_end)
    result.wall_s = time.perf_counter() - wall0
    result.sim_s = t_end - t0
    record, _ = monitor(loop, draw, result, model, t_hit)
    _frame_cpu(loop, result, record.t_hit if record is not None else t_hit)
    if loop.sim is not None:
        loop.sim.park(ctx)
    if learn and record is not None:
        tic = time.perf_counter()
        if reward_source == "truth" and np.isfinite(result.height):
            params = [*finite_landing(np.asarray(result.landing), draw.goal), result.height]
        elif reward_source == "tracker" and np.isfinite(result.height_estimate):
            params = [*finite_landing(np.asarray(result.landing_estimate), draw.goal)]
            params.append(result.height_estimate)
        else:
            params = None
        if params is not None:
            agent.observe(
                np.asarray(result.observed_state),
                draw.goal,
                np.asarray(result.executed_action),
                np.asarray(params),
            )
            agent.train()
            policy = loop.controller.policy
            policy.set_agent(policy.GetMyMutableContextFromRoot(ctx), agent)
            result.reward_params = [float(v) for v in params]
            result.learned = True
        result.train_s = time.perf_counter() - tic
    return result


def run_episodes(
    loop: ClosedLoop,
    agent: AprgAgent,
    balls: BallSource,
    episodes: int,
    learn: bool = True,
    gap_s: float = 0.5,
    reward_source: str | None = None,
    model=None,
    start: int = 0,
    progress: Callable[[EpisodeResult, list[EpisodeResult]], None] | None = None,
) -> list[EpisodeResult]:
    """Play ``episodes`` balls (``start`` .. ``start + episodes - 1``), ``gap_s`` s apart
    after each landing, learning between them. ``model`` (a ``RobotModel``) enables the racket
    tracking error and the collision query on the executed motion."""
    results: list[EpisodeResult] = []
    for i in range(start, start + episodes):
        result = run_episode(loop, agent, balls.draw(i), learn, reward_source, model)
        results.append(result)
        if progress is not None:
            progress(result, results)
        loop.simulator.AdvanceTo(loop.time + gap_s)
    return results


__all__ = ["TIMING_FIELDS", "EpisodeResult", "monitor", "run_episode", "run_episodes"]
