"""Trajectory backends side by side: Ruckig and Drake's KinematicTrajectoryOptimization (KTO).

For ``--balls`` hitting states per scenario (``benchmarks/planning.py``'s ``hitting_states``:
the scenario's balls, uniform actions, seeded) each stroke is planned from the ready pose at rest
with the full ``StrokePlanner`` (IK, the three segments, every limit and collision check) once
per backend (``PlannerConfig.trajectory_backend``), the lead being the ball's flight time less
``--prediction-delay`` (0.10 s), as in planning.py.

Per backend: plan time of ``StrokePlanner.plan`` (wall clock and CPU thread time; median and
p95 over all plans; the targets are 5 / 15 ms on one core), the feasible fraction (overall and
per scenario), the rejection reasons, the racket's hit errors on the 4 ms command stream as the
controller interpolates it (``executed_error``: position, orientation, velocity) and
``limit_violations`` on those commands, plus the strokes feasible with one backend and not with
the other. The planners alternate stroke by stroke, so machine load affects both alike.

Run (one core): ``taskset -c 1 python benchmarks/trajectory_backends.py``; writes
``benchmarks/results/trajectory_backends.json`` and prints a short table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
from planning import _reason_key, command_grid, executed_error, hitting_states

from ttdrake.kinematics.planner import (
    CONTROL_PERIOD,
    PlannerConfig,
    StrokePlanner,
    StrokeRequest,
    limit_violations,
)
from ttdrake.kinematics.robot import Q_READY, build_robot_model
from ttdrake.kinematics.trajectory import JointState
from ttdrake.scenarios import SCENARIO_NAMES

BACKENDS = ("ruckig", "kto")


def run(args: argparse.Namespace) -> dict:
    model = build_robot_model()
    planners = {
        name: StrokePlanner(model, PlannerConfig(trajectory_backend=name)) for name in BACKENDS
    }
    start = JointState(Q_READY)
    warm = StrokeRequest(np.array([-0.2, 0.0, 0.3]), np.array([-4.0, 0.0, 0.5]), np.zeros(3), 0.8)
    for planner in planners.values():
        for _ in range(3):
            planner.plan(warm, start, 0.0)
    stats = {
        name: {"wall": [], "cpu": [], "pos": [], "ang": [], "vel": [], "viol": 0, "why": {}}
        for name in BACKENDS
    }
    feasible = {name: {} for name in BACKENDS}
    only = {name: 0 for name in BACKENDS}
    for scenario in SCENARIO_NAMES:
        hit, t_flight, actions = hitting_states(scenario, args.balls, args.seed)
        leads = t_flight - args.prediction_delay
        ok = {name: 0 for name in BACKENDS}
        for i in range(len(hit)):
            request = StrokeRequest(hit[i, :3], hit[i, 3:6], actions[i], leads[i])
            verdict = {}
            for name, planner in planners.items():
                s = stats[name]
                tic, cpu = time.perf_counter(), time.thread_time()
                plan = planner.plan(request, start, 0.0)
                s["wall"].append(1e3 * (time.perf_counter() - tic))
                s["cpu"].append(1e3 * (time.thread_time() - cpu))
                verdict[name] = plan.feasible
                if not plan.feasible:
                    key = _reason_key(plan.reason)
                    s["why"][key] = s["why"].get(key, 0) + 1
                    continue
                ok[name] += 1
                pos, ang, vel = executed_error(planner, plan, 0.0)
                s["pos"].append(pos)
                s["ang"].append(ang)
                s["vel"].append(vel)
                s["viol"] += limit_violations(
                    plan.trajectory.positions(command_grid(plan, 0.0)), CONTROL_PERIOD
                )
            for a, b in ((BACKENDS[0], BACKENDS[1]), (BACKENDS[1], BACKENDS[0])):
                only[a] += verdict[a] and not verdict[b]
        for name in BACKENDS:
            feasible[name][scenario] = ok[name] / len(hit)
    results = {}
    for name in BACKENDS:
        s = stats[name]
        n_ok = len(s["pos"])
        results[name] = {
            "plan_time_ms_median": float(np.median(s["wall"])),
            "plan_time_ms_p95": float(np.percentile(s["wall"], 95)),
            "plan_cpu_ms_median": float(np.median(s["cpu"])),
            "plan_cpu_ms_p95": float(np.percentile(s["cpu"], 95)),
            "plans_timed": len(s["wall"]),
            "feasible_fraction": n_ok / len(s["wall"]),
            "feasible_fraction_by_scenario": feasible[name],
            "rejection_reasons": dict(sorted(s["why"].items(), key=lambda kv: -kv[1])),
            "racket_position_error_mm_max": 1e3 * max(s["pos"], default=0.0),
            "racket_orientation_error_deg_max": float(np.rad2deg(max(s["ang"], default=0.0))),
            "racket_velocity_error_mps_max": max(s["vel"], default=0.0),
            "limit_violations": int(s["viol"]),
            "feasible_only_with_this_backend": int(only[name]),
        }
    kto = planners["kto"].backend
    return {
        "backends": results,
        "kto_control_points": {
            "fixed_duration": kto.num_control_points,
            "free_duration": kto.free_control_points,
        },
        "hitting_states_per_scenario": args.balls,
        "prediction_delay_s": args.prediction_delay,
        "seed": args.seed,
        "targets_ms_median_p95": [5.0, 15.0],
        "load_average_at_end": list(os.getloadavg()),
        "cpu_affinity": sorted(os.sched_getaffinity(0)),
        "machine": platform.processor() or platform.machine(),
    }


def _table(result: dict) -> str:
    rows = [
        f"{'backend':8} {'wall ms med/p95':>16} {'cpu ms med/p95':>16} {'feasible':>9} "
        f"{'only':>5} {'pos mm':>8} {'vel m/s':>8} {'viol':>5}"
    ]
    for name, r in result["backends"].items():
        rows.append(
            f"{name:8} {r['plan_time_ms_median']:7.2f}/{r['plan_time_ms_p95']:<8.2f} "
            f"{r['plan_cpu_ms_median']:7.2f}/{r['plan_cpu_ms_p95']:<8.2f} "
            f"{r['feasible_fraction']:9.3f} {r['feasible_only_with_this_backend']:5d} "
            f"{r['racket_position_error_mm_max']:8.4f} {r['racket_velocity_error_mps_max']:8.4f} "
            f"{r['limit_violations']:5d}"
        )
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--balls", type=int, default=30, help="hitting states per scenario")
    parser.add_argument("--prediction-delay", type=float, default=0.10, help="s after launch")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--out",
        type=Path,
        default=Path(__file__).parent / "results" / "trajectory_backends.json",
    )
    args = parser.parse_args()
    result = run(args)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(_table(result))


if __name__ == "__main__":
    main()
