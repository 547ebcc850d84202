"""Scan of the robot's base position and ready pose for the stroke planner's feasible fraction.

For each base position (A1 axis at x_T, base plate at z_T; centred on y_T = 0, facing the
opponent) the ready pose is tuned by a coordinate search over its joint angles (steps of 6, 3
and 1.5 deg per joint, starting from ``ttdrake.kinematics.robot.Q_READY``). The objective is
the smallest feasible fraction over the learning scenarios plus a tenth of their mean, on
hitting states drawn as in benchmarks/planning.py (uniform actions over the paper's box, lead =
flight time - 0.10 s, plans from the ready pose at rest) but from a different seed
(``--seed``, default 7), so that the choice is not fitted to the benchmark's own states
(benchmarks/planning.py uses seed 0).

Writes benchmarks/results/base_pose_scan.json: every base position with its tuned ready pose,
its per-scenario feasible fractions and the objective; the best first.

Run (the committed files; about 3-13 min per base position on one core with the search, 10 s
without; ``--jobs 2`` runs base positions in parallel):

- ``python benchmarks/base_pose_scan.py --x -0.75 -0.78 -0.81 --z -0.60 -0.55 --jobs 2``
  writes base_pose_scan.json (the ready pose searched from Q_READY);
- ``python benchmarks/base_pose_scan.py --no-tune --q-start-deg -9 7.91 -104.28 0 54.09 0
  --x -0.72 -0.78 -0.84 --z -0.70 -0.65 -0.60 -0.55 -0.50 -0.45 --jobs 2
  --out benchmarks/results/base_pose_scan_fixed_ready.json`` keeps the previous ready pose.
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from planning import hitting_states
from pydrake.math import RigidTransform

from ttdrake.kinematics.planner import PlannerConfig, StrokePlanner, StrokeRequest
from ttdrake.kinematics.robot import Q_MAX, Q_MIN, Q_READY, build_robot_model
from ttdrake.kinematics.trajectory import JointState
from ttdrake.scenarios import SCENARIO_NAMES

PREDICTION_DELAY = 0.10  # s, as benchmarks/planning.py
STEPS_DEG = (6.0, 3.0, 1.5)


def scenario_states(n: int, seed: int) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per scenario: (hit_state (n, 9), lead (n,), actions (n, 3)), drawn as planning.py does."""
    out = {}
    for name in SCENARIO_NAMES:
        hit, t_flight, actions = hitting_states(name, n, seed)
        out[name] = (hit, t_flight - PREDICTION_DELAY, actions)
    return out


def feasible_fractions(planner: StrokePlanner, q_ready: np.ndarray, states) -> dict[str, float]:
    """Feasible fraction per scenario of strokes planned from ``q_ready`` at rest."""
    planner.q_ready = q_ready
    start = JointState(q_ready)
    fractions = {}
    for name, (hit, leads, actions) in states.items():
        ok = 0
        for i in range(len(hit)):
            request = StrokeRequest(hit[i, :3], hit[i, 3:6], actions[i], leads[i])
            ok += planner.plan(request, start, 0.0).feasible
        fractions[name] = ok / len(hit)
    return fractions


def objective(fractions: dict[str, float]) -> float:
    values = np.array(list(fractions.values()))
    return float(values.min() + 0.1 * values.mean())


def scan_base(
    base_x: float, base_z: float, n: int, seed: int, tune: bool, q_start: np.ndarray
) -> dict:
    """Tune the ready pose for one base position, from ``q_start`` (rad); returns its record."""
    tic = time.time()
    model = build_robot_model(RigidTransform(np.array([base_x, 0.0, base_z])))
    planner = StrokePlanner(model, PlannerConfig())
    states = scenario_states(n, seed)
    q = np.asarray(q_start, dtype=float).copy()
    best = feasible_fractions(planner, q, states)
    score = objective(best)
    evaluations = 1
    for step in STEPS_DEG if tune else ():
        improved = True
        while improved:
            improved = False
            for j in range(len(q)):
                for sign in (1.0, -1.0):
                    trial = q.copy()
                    trial[j] = np.clip(trial[j] + sign * np.deg2rad(step), Q_MIN[j], Q_MAX[j])
                    if np.allclose(trial, q):
                        continue
                    fractions = feasible_fractions(planner, trial, states)
                    evaluations += 1
                    if objective(fractions) > score + 1e-12:
                        q, best, score, improved = trial, fractions, objective(fractions), True
                        print(
                            f"  base ({base_x:+.2f}, {base_z:+.2f}) step {step} deg: "
                            f"A{j + 1} -> {np.rad2deg(q[j]):.1f} deg, objective {score:.4f}",
                            flush=True,
                        )
                        break
    return {
        "base_x_m": base_x,
        "base_z_m": base_z,
        "q_ready_rad": [round(float(v), 4) for v in q],
        "q_ready_deg": [round(float(v), 2) for v in np.rad2deg(q)],
        "feasible_fraction": best,
        "feasible_fraction_min": min(best.values()),
        "objective": score,
        "evaluations": evaluations,
        "seconds": round(time.time() - tic, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--x", nargs="+", type=float, default=[-0.78], help="A1 axis x_T (m)")
    parser.add_argument("--z", nargs="+", type=float, default=[-0.65], help="base plate z_T (m)")
    parser.add_argument("--balls", type=int, default=100, help="hitting states per scenario")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--no-tune", action="store_true", help="keep Q_READY (no search)")
    parser.add_argument(
        "--q-start-deg",
        nargs=6,
        type=float,
        default=None,
        help="ready pose to start the search from (deg; default Q_READY)",
    )
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument(
        "--out", type=Path, default=Path(__file__).parent / "results" / "base_pose_scan.json"
    )
    args = parser.parse_args()
    grid = [(x, z) for x in args.x for z in args.z]
    tune = not args.no_tune
    q_start = Q_READY if args.q_start_deg is None else np.deg2rad(args.q_start_deg)
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = [
            pool.submit(scan_base, x, z, args.balls, args.seed, tune, q_start) for x, z in grid
        ]
        records = []
        for fut in futures:
            rec = fut.result()
            records.append(rec)
            print(
                f"base ({rec['base_x_m']:+.2f}, {rec['base_z_m']:+.2f}): min "
                f"{rec['feasible_fraction_min']:.3f}, q_ready {rec['q_ready_deg']} deg "
                f"({rec['seconds']} s)",
                flush=True,
            )
    records.sort(key=lambda r: -r["objective"])
    result = {
        "hitting_states_per_scenario": args.balls,
        "seed": args.seed,
        "prediction_delay_s": PREDICTION_DELAY,
        "planner": {"roll_offsets_deg": list(PlannerConfig().roll_offsets_deg)},
        "tuned_ready_pose": tune,
        "q_start_deg": [round(float(v), 2) for v in np.rad2deg(q_start)],
        "records": records,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
