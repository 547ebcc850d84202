"""Stroke planning benchmark: plan time, accuracy at the hit, limits, collisions, feasibility.

Hitting states come from every learning scenario (``ttdrake.scenarios.make_scenario``), ``--balls``
per scenario, each paired with an action drawn uniformly over the paper's action box (alpha
U(-20, 20) deg, beta U(-30, 30) deg, racket speed U(0, 2) m/s). The planner plans from the ready
pose at rest, with its default configuration: where the paper's blade roll (gamma) fails, it
tries the rolls of ``PlannerConfig.roll_offsets_deg`` about the face normal (the bounce is the
same). ``rolled_fraction`` is the share of feasible first plans that needed a roll, and
``feasible_fraction_paper_roll`` the feasible fraction without the search.
``feasible_fraction_other_seeds`` repeats the count on fresh hitting states (``--other-seeds``),
which shows how much a 200-ball fraction varies.

Worlds: the hitting states above come from the scenarios' default physics, the paper's elastic
bounces. ``feasible_fraction_realistic`` (and ``_min``, ``_other_seeds``,
``rejection_reasons_realistic``) counts the same draws (same seeds, first plans only) in the
realistic world (``make_scenario(name, physics="realistic")``: table restitution 0.93 and
friction), whose balls arrive lower at the hitting plane.

RSI correction window: the planner keeps every stroke within +-90 deg of the ready pose, where
RSI starts (``PlannerConfig.rsi_start``, ``rsi_window_rad``). ``rsi_window_rejections`` counts
the first plans rejected for it (their final reason), ``window_violations`` the command samples
of accepted plans outside it (0 by construction), and a planner without the window
(``rsi_start=None``) gives ``feasible_fraction_without_window`` and
``leaving_window_without_it``: the share of its feasible plans whose commands leave the window
(strokes the controller would have refused).

Lead time (choose, documented): the paper's robot starts moving on early predictions. A ball's
lead is its flight time from the launch (the serve, the opponent's stroke, the machine; the
scenario's ``hit_time``) less ``--prediction-delay`` (0.10 s: about 15 frames at 150 fps for the
EKF's first usable hit prediction). That gives 0.4 to 0.9 s. ``by_prediction_delay`` repeats the
feasibility count for later starts, and ``by_fixed_lead_s`` for fixed leads; 0.35 s is about
the time left when the ball bounces on the robot's half (planning only then).

``replan`` (per scenario): the first plan uses an early prediction (hit point off by N(0, 3 cm)
in y and z, hit time off by N(0, 10 ms)); 0.3 s before the hit (about the bounce) the stroke is
re-planned on the true state from the commanded state at that instant; feasible if both plans are.

Wind-up strokes (``PlannerConfig.wind_up``, the default: ``ttdrake.kinematics.wind_up``):
``wind_up_fraction`` is the share of feasible first plans that are wind-ups (the rest did not
have the lead for one, or it failed a check, and are the single segment). ``late_refinement``
measures the re-plan they are for, per world ("paper", "realistic") and scenario, on the same
draws: a first plan from the ready pose at rest 0.8 s before the hit, then, 0.25 s before the
hit, the hit point moved by 2 cm in the hitting plane (a uniform direction in y_T, z_T) and the
hit time by 15 ms (a random sign), planned from the commanded state then (the closed loop's
refinement after the serve's bounce). ``late_refinement_feasible_fraction`` is the share of the
feasible first plans whose refinement is accepted, ``..._without_wind_up`` the same with
``wind_up=False``; ``late_refinement_first_plan_fraction`` (and ``_without_wind_up``) the
feasible first plans, ``late_refinement_wind_up_fraction`` the wind-ups among them, and
``late_refinement_plan_time_ms`` the median and p95 wall-clock time of the refinements.

Per plan: wall-clock time of ``StrokePlanner.plan`` (IK + trajectory + all checks; run the script
on one core: ``taskset -c 0``, ``NUMBA_NUM_THREADS=1``), and its CPU time (thread time), which a
shared, loaded machine does not inflate with preemption (``load_average_at_end`` records the
load). The executed trajectory is the 4 ms
command stream as sent (anchored at the planning instant), interpolated linearly as the
controller does; at the hit time its interpolated angles and its segment slope give the racket
pose (FK) and velocity (J qd), compared with the request. ``limit_violations`` counts command
samples outside the position limits or with steps over the velocity limits; ``collisions``
re-checks every command sample of every feasible plan with SceneGraph's HasCollisions
(independently of the planner's collision screen).

Run: ``taskset -c 0 python benchmarks/planning.py`` (writes benchmarks/results/planning.json).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from ttdrake.kinematics.planner import (
    CONTROL_PERIOD,
    PlannerConfig,
    StrokePlan,
    StrokePlanner,
    StrokeRequest,
    limit_violations,
)
from ttdrake.kinematics.robot import Q_READY, X_TK
from ttdrake.kinematics.trajectory import JointState
from ttdrake.physics.racket import ALPHA_RANGE, BETA_RANGE, SPEED_RANGE
from ttdrake.scenarios import SCENARIO_NAMES

REPLAN_BEFORE_HIT = 0.3  # s, when the refined prediction arrives (about the bounce)
# The late refinement: first plan LEAD s before the hit, refined BEFORE s before it, the hit
# point moved by MOVED m in the hitting plane and the hit time by SHIFT s (random sign).
LATE_REFINEMENT = {"lead_s": 0.8, "before_hit_s": 0.25, "moved_m": 0.02, "time_shift_s": 0.015}


def hitting_states(
    name: str, n: int, seed: int, physics: str | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(hit_state (n, 9), hit_time (n,), actions (n, 3)) for one scenario, seeded; ``physics``
    names the world ("paper" or "realistic"; None: the scenario's default, the paper's)."""
    from ttdrake.scenarios import make_scenario

    rng = np.random.default_rng(seed)
    overrides = {} if physics is None else {"physics": physics}
    balls = make_scenario(name, **overrides).sample(rng, n)
    actions = np.stack(
        [
            rng.uniform(*ALPHA_RANGE, n),
            rng.uniform(*BETA_RANGE, n),
            rng.uniform(*SPEED_RANGE, n),
        ],
        axis=1,
    )
    return np.asarray(balls.hit_state), np.asarray(balls.hit_time), actions


def executed_error(planner: StrokePlanner, plan: StrokePlan, t0: float) -> tuple[float, ...]:
    """Position (m), orientation (rad) and velocity (m/s) error of the racket at the hit on the
    executed (4 ms, linearly interpolated) command stream anchored at t0."""
    dt = planner.config.control_period
    t_hit = plan.t_hit
    k = int(np.floor((t_hit - t0) / dt + 1e-9))
    qa, qb = plan.trajectory.positions(np.array([t0 + k * dt, t0 + (k + 1) * dt]))
    w = (t_hit - (t0 + k * dt)) / dt
    q = (1.0 - w) * qa + w * qb
    qd = (qb - qa) / dt
    model = planner.model
    X = model.X_TR(q)
    target = plan.target
    pos = float(np.linalg.norm(X.translation() - target.X_TR.translation()))
    R_err = X.rotation().inverse().multiply(target.X_TR.rotation())
    ang = float(abs(R_err.ToAngleAxis().angle()))
    V = model.racket_spatial_velocity(q, qd)
    vel = float(np.linalg.norm(V[3:] - target.V_TR[3:]))
    return pos, ang, vel


def command_grid(plan: StrokePlan, t0: float) -> np.ndarray:
    traj = plan.trajectory
    return t0 + CONTROL_PERIOD * np.arange(int((traj.t_end - t0) / CONTROL_PERIOD) + 2)


def _reason_key(reason: str) -> str:
    return reason.split(":")[0].split(" at t")[0].split(" (")[0][:60]


def feasibility(planner: StrokePlanner, states, leads: np.ndarray) -> tuple[float, dict]:
    """Fraction of feasible plans from the ready pose at rest, and the rejection reasons."""
    hit, _, actions = states
    start = JointState(Q_READY)
    ok, why = 0, {}
    for i in range(len(hit)):
        plan = planner.plan(StrokeRequest(hit[i, :3], hit[i, 3:6], actions[i], leads[i]), start, 0)
        ok += plan.feasible
        if not plan.feasible:
            key = _reason_key(plan.reason)
            why[key] = why.get(key, 0) + 1
    return ok / max(len(hit), 1), why


def late_refinement(planner: StrokePlanner, states, seed: int) -> dict:
    """The late refinement (``LATE_REFINEMENT``, see the module docstring) on one scenario's
    hitting states: counts of first plans, wind-ups among them and accepted refinements, the
    refinements' plan times (ms) and their rejection reasons."""
    hit, _, actions = states
    lead, before = LATE_REFINEMENT["lead_s"], LATE_REFINEMENT["before_hit_s"]
    rng = np.random.default_rng(seed)
    angle = rng.uniform(0.0, 2.0 * np.pi, len(hit))
    sign = rng.choice([-1.0, 1.0], len(hit))
    start, t_re = JointState(Q_READY), lead - before
    firsts = winds = accepted = 0
    times_ms, why = [], {}
    for i in range(len(hit)):
        first = planner.plan(StrokeRequest(hit[i, :3], hit[i, 3:6], actions[i], lead), start, 0)
        if not first.feasible:
            continue
        firsts += 1
        winds += first.q_wind is not None
        shift = LATE_REFINEMENT["moved_m"] * np.array([0.0, np.cos(angle[i]), np.sin(angle[i])])
        refined = StrokeRequest(
            hit[i, :3] + shift,
            hit[i, 3:6],
            actions[i],
            lead + sign[i] * LATE_REFINEMENT["time_shift_s"],
        )
        tic = time.perf_counter()
        second = planner.plan(refined, first.trajectory.sample(t_re), t_re, first.q_hit)
        times_ms.append(1e3 * (time.perf_counter() - tic))
        accepted += second.feasible
        if not second.feasible:
            key = _reason_key(second.reason)
            why[key] = why.get(key, 0) + 1
    return {"firsts": firsts, "winds": winds, "accepted": accepted, "ms": times_ms, "why": why}


def run(args: argparse.Namespace) -> dict:
    planner = StrokePlanner(config=PlannerConfig())
    start = JointState(Q_READY)
    # Warm up (numba kernels load from their cache, Drake allocates its solver).
    warm = StrokeRequest(np.array([-0.2, 0.0, 0.3]), np.array([-4.0, 0.0, 0.5]), np.zeros(3), 0.8)
    for _ in range(3):
        planner.plan(warm, start, 0.0)
    rng = np.random.default_rng(args.seed + 1)
    states = {name: hitting_states(name, args.balls, args.seed) for name in SCENARIO_NAMES}
    times_ms, times_feasible_ms, cpu_ms = [], [], []
    pos_err, ang_err, vel_err = [0.0], [0.0], [0.0]
    violations = collisions = 0
    feasible, replan, reasons, replan_reasons, leads_used = {}, {}, {}, {}, {}
    rolled_fraction, window_rejections, wind_up_fraction = {}, {}, {}
    window_violations = 0
    window = planner.config.rsi_window_rad

    def outside_window(q: np.ndarray) -> int:
        return int(np.sum(np.any(np.abs(q - Q_READY) > window + 1e-9, axis=1)))

    for name, (hit, t_flight, actions) in states.items():
        leads = t_flight - args.prediction_delay
        leads_used[name] = [float(np.min(leads)), float(np.median(leads)), float(np.max(leads))]
        ok, why, rolled, winds = 0, {}, 0, 0
        ok_re, why_re = 0, {}
        for i in range(len(hit)):
            request = StrokeRequest(hit[i, :3], hit[i, 3:6], actions[i], leads[i])
            tic, cpu = time.perf_counter(), time.thread_time()
            plan = planner.plan(request, start, 0.0)
            dt_ms = 1e3 * (time.perf_counter() - tic)
            times_ms.append(dt_ms)
            cpu_ms.append(1e3 * (time.thread_time() - cpu))
            if not plan.feasible:
                key = _reason_key(plan.reason)
                why[key] = why.get(key, 0) + 1
                window_rejections[name] = window_rejections.get(name, 0) + plan.reason.startswith(
                    "outside the RSI correction window"
                )
            else:
                times_feasible_ms.append(dt_ms)
                ok += 1
                rolled += plan.roll != 0.0
                winds += plan.q_wind is not None
                e = executed_error(planner, plan, 0.0)
                pos_err.append(e[0])
                ang_err.append(e[1])
                vel_err.append(e[2])
                q_cmd = plan.trajectory.positions(command_grid(plan, 0.0))
                violations += limit_violations(q_cmd, CONTROL_PERIOD)
                window_violations += outside_window(q_cmd)
                collisions += sum(planner.model.has_collisions(q) for q in q_cmd)
            # Re-planning: early noisy prediction first, the true state 0.3 s before the hit.
            early = StrokeRequest(
                hit[i, :3] + rng.normal(0.0, 0.03, 3) * np.array([0.0, 1.0, 1.0]),
                hit[i, 3:6],
                actions[i],
                leads[i] + rng.normal(0.0, 0.01),
            )
            first = planner.plan(early, start, 0.0)
            if not first.feasible:
                key = "early: " + _reason_key(first.reason)
                why_re[key] = why_re.get(key, 0) + 1
                continue
            t_re = max(leads[i] - REPLAN_BEFORE_HIT, 0.0)
            tic, cpu = time.perf_counter(), time.thread_time()
            second = planner.plan(request, first.trajectory.sample(t_re), t_re, first.q_hit)
            times_ms.append(1e3 * (time.perf_counter() - tic))
            cpu_ms.append(1e3 * (time.thread_time() - cpu))
            if not second.feasible:
                key = "refined: " + _reason_key(second.reason)
                why_re[key] = why_re.get(key, 0) + 1
                continue
            ok_re += 1
            times_feasible_ms.append(times_ms[-1])
            e = executed_error(planner, second, t_re)
            pos_err.append(e[0])
            ang_err.append(e[1])
            vel_err.append(e[2])
            q_cmd = second.trajectory.positions(command_grid(second, t_re))
            violations += limit_violations(q_cmd, CONTROL_PERIOD)
            window_violations += outside_window(q_cmd)
            collisions += sum(planner.model.has_collisions(q) for q in q_cmd)
        feasible[name] = ok / len(hit)
        window_rejections.setdefault(name, 0)
        rolled_fraction[name] = rolled / max(ok, 1)
        wind_up_fraction[name] = winds / max(ok, 1)
        replan[name] = ok_re / len(hit)
        reasons[name] = why
        replan_reasons[name] = why_re
    paper_roll = StrokePlanner(planner.model, PlannerConfig(roll_offsets_deg=()))
    feasible_paper_roll = {
        name: feasibility(paper_roll, s, s[1] - args.prediction_delay)[0]
        for name, s in states.items()
    }
    no_window = StrokePlanner(planner.model, PlannerConfig(rsi_start=None))
    without_window, leaving = {}, {}
    for name, (hit, t_flight, actions) in states.items():
        leads = t_flight - args.prediction_delay
        ok = out = 0
        for i in range(len(hit)):
            request = StrokeRequest(hit[i, :3], hit[i, 3:6], actions[i], leads[i])
            plan = no_window.plan(request, start, 0.0)
            if plan.feasible:
                ok += 1
                out += outside_window(plan.trajectory.positions(command_grid(plan, 0.0))) > 0
        without_window[name] = ok / len(hit)
        leaving[name] = out / max(ok, 1)
    other_seeds = {}
    for seed in args.other_seeds:
        fresh = {name: hitting_states(name, args.balls, seed) for name in SCENARIO_NAMES}
        other_seeds[str(seed)] = {
            name: feasibility(planner, s, s[1] - args.prediction_delay)[0]
            for name, s in fresh.items()
        }
    by_delay = {}
    for delay in args.more_delays:
        by_delay[f"{delay:.2f}"] = {
            name: feasibility(planner, s, s[1] - delay)[0] for name, s in states.items()
        }
    by_lead = {}
    for lead in args.fixed_leads:
        by_lead[f"{lead:.2f}"] = {
            name: feasibility(planner, s, np.full(len(s[0]), lead))[0] for name, s in states.items()
        }
    # The realistic world: the same draws with the realistic table bounce (lower balls).
    realistic, realistic_reasons, realistic_other = {}, {}, {}
    realistic_states = {}
    for seed in [args.seed, *args.other_seeds]:
        fractions = {}
        for name in SCENARIO_NAMES:
            s = hitting_states(name, args.balls, seed, "realistic")
            fractions[name], why = feasibility(planner, s, s[1] - args.prediction_delay)
            if seed == args.seed:
                realistic_reasons[name] = why
                realistic_states[name] = s
        if seed == args.seed:
            realistic = fractions
        else:
            realistic_other[str(seed)] = fractions
    # The late refinement, with and without the wind-up, in both worlds.
    without_wind_up = StrokePlanner(planner.model, PlannerConfig(wind_up=False))
    late: dict[str, dict] = {}
    for world, world_states in (("paper", states), ("realistic", realistic_states)):
        for k, (name, s) in enumerate(world_states.items()):
            for key, p in (("wind_up", planner), ("without", without_wind_up)):
                seed = [args.seed, 2, k, int(world == "realistic")]
                late.setdefault(key, {}).setdefault(world, {})[name] = late_refinement(p, s, seed)

    def late_fraction(key: str, count: str, of: str | None = "firsts") -> dict:
        """{world: {scenario: the count / ``of`` (None: per hitting state)}} of ``late[key]``."""
        return {
            world: {name: r[count] / max(r[of] if of else args.balls, 1) for name, r in per.items()}
            for world, per in late[key].items()
        }

    def late_times(key: str) -> list[float]:
        ms = [t for per in late[key].values() for r in per.values() for t in r["ms"]]
        return [float(np.median(ms)), float(np.percentile(ms, 95))]

    return {
        "plan_time_ms_median": float(np.median(times_ms)),
        "plan_time_ms_p95": float(np.percentile(times_ms, 95)),
        "plan_time_ms_median_feasible": float(np.median(times_feasible_ms)),
        "plan_time_ms_p95_feasible": float(np.percentile(times_feasible_ms, 95)),
        "plan_cpu_ms_median": float(np.median(cpu_ms)),
        "plan_cpu_ms_p95": float(np.percentile(cpu_ms, 95)),
        "plans_timed": len(times_ms),
        "load_average_at_end": list(os.getloadavg()),
        "racket_position_error_mm_max": 1e3 * max(pos_err),
        "racket_orientation_error_deg_max": float(np.rad2deg(max(ang_err))),
        "racket_velocity_error_mps_max": max(vel_err),
        "limit_violations": int(violations),
        "collisions": int(collisions),
        "feasible_fraction": feasible,
        "feasible_fraction_min": min(feasible.values()),
        "feasible_fraction_other_seeds": other_seeds,
        "rolled_fraction": rolled_fraction,
        "feasible_fraction_paper_roll": feasible_paper_roll,
        "roll_offsets_deg": list(planner.config.roll_offsets_deg),
        "rsi_window_deg": float(np.rad2deg(window)),
        "rsi_window_rejections": window_rejections,
        "window_violations": int(window_violations),
        "feasible_fraction_without_window": without_window,
        "leaving_window_without_it": leaving,
        "replan_feasible_fraction": replan,
        "rejection_reasons": reasons,
        "replan_rejection_reasons": replan_reasons,
        "hitting_states_per_scenario": args.balls,
        "prediction_delay_s": args.prediction_delay,
        "lead_time_s_min_median_max": leads_used,
        "by_prediction_delay": by_delay,
        "by_fixed_lead_s": by_lead,
        "feasible_fraction_realistic": realistic,
        "feasible_fraction_realistic_min": min(realistic.values()),
        "feasible_fraction_realistic_other_seeds": realistic_other,
        "rejection_reasons_realistic": realistic_reasons,
        "wind_up_fraction": wind_up_fraction,
        "late_refinement_setup": LATE_REFINEMENT,
        "late_refinement_feasible_fraction": late_fraction("wind_up", "accepted"),
        "late_refinement_feasible_fraction_without_wind_up": late_fraction("without", "accepted"),
        "late_refinement_first_plan_fraction": late_fraction("wind_up", "firsts", None),
        "late_refinement_first_plan_fraction_without_wind_up": late_fraction(
            "without", "firsts", None
        ),
        "late_refinement_wind_up_fraction": late_fraction("wind_up", "winds"),
        "late_refinement_plan_time_ms_median_p95": late_times("wind_up"),
        "late_refinement_plan_time_ms_median_p95_without_wind_up": late_times("without"),
        "late_refinement_rejection_reasons": {
            world: {name: r["why"] for name, r in per.items()}
            for world, per in late["wind_up"].items()
        },
        "control_period_s": CONTROL_PERIOD,
        "base_pose_p_TB_m": X_TK.translation().tolist(),
        "q_ready_rad": Q_READY.tolist(),
        "seed": args.seed,
        "cpu_affinity": sorted(os.sched_getaffinity(0)),
        "numba_threads": os.environ.get("NUMBA_NUM_THREADS", "default"),
        "machine": platform.processor() or platform.machine(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--balls", type=int, default=200, help="hitting states per scenario")
    parser.add_argument("--prediction-delay", type=float, default=0.10, help="s after launch")
    parser.add_argument("--more-delays", nargs="*", type=float, default=[0.20, 0.30])
    parser.add_argument("--fixed-leads", nargs="*", type=float, default=[0.35, 0.50, 0.80])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--other-seeds",
        nargs="*",
        type=int,
        default=[1, 2, 3],
        help="feasible fractions only, on fresh hitting states (how much 200 balls vary)",
    )
    parser.add_argument(
        "--out", type=Path, default=Path(__file__).parent / "results" / "planning.json"
    )
    args = parser.parse_args()
    result = run(args)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
