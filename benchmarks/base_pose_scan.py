"""Scan of the robot's base position and ready pose for the stroke planner's feasible fraction.

For each base position (A1 axis at x_T, base plate at z_T; centred on y_T = 0, facing the
opponent) the ready pose is tuned by a coordinate search over its joint angles (steps of 6, 3
and 1.5 deg per joint by default, ``--steps``, starting from ``ttdrake.kinematics.robot.Q_READY``
or ``--q-start-deg``). Every candidate ready pose is also the pose RSI starts from: the planner's
``q_ready`` and its RSI correction window's centre (``rsi_start``, +-90 deg) both move with it.
The objective is the smallest feasible fraction over the learning scenarios in every world
(``--worlds``: the paper's elastic bounces and the realistic table, ``make_scenario(name,
physics=...)``) plus a tenth of their mean, on hitting states drawn as in benchmarks/planning.py
(uniform actions over the paper's box, lead = flight time - 0.10 s, plans from the ready pose at
rest, the full planner with its blade-roll search) but from a different seed (``--seed``,
default 7), so that the choice is not fitted to the benchmark's own states (benchmarks/
planning.py uses seed 0).

A trial pose's count stops as soon as it can no longer beat the best pose so far (the objective
with every remaining ball counted feasible is no higher), its worst scenarios first: the search
takes the same steps as with full counts, only faster. Scenarios whose hitting states and actions
are identical (serve_v_play and serve_x_play differ only in their goals) are planned once.

Writes ``--out`` (default benchmarks/results/base_pose_scan.json): every base position with its
tuned ready pose, its feasible fractions per world and scenario and the objective; the best
first.

Run (the committed files; NUMBA_NUM_THREADS=1 taskset -c 1 on a shared machine; each file's
``command`` and ``seconds`` record the call and its run time):

- ``python benchmarks/base_pose_scan.py --x -0.72 -0.78 -0.84 --z -0.55 -0.60 -0.65 -0.70
  -0.75 --steps 6 --out benchmarks/results/base_pose_scan_coarse.json``: the coarse grid, one
  6 deg pass of the ready-pose search from the Q_READY of that time ([0.1048, 0.3474, -1.82, 0,
  0.944, 0] rad, the file's ``q_start_deg``; ``--q-start-deg`` gives it again) (23 min);
- ``python benchmarks/base_pose_scan.py --x -0.75 -0.78 -0.81 --z -0.57 -0.60 -0.63 -0.66
  --start-from benchmarks/results/base_pose_scan_coarse.json``: the refinement (writes
  base_pose_scan.json), each base searched with 6, 3 and 1.5 deg steps from its nearest coarse
  base's ready pose (18 min);
- ``python benchmarks/base_pose_scan.py --x -0.78 -0.81 --z -0.57 -0.60 -0.63 -0.66 --balls 200
  --seed 11 --no-tune --start-from benchmarks/results/base_pose_scan.json --out
  benchmarks/results/base_pose_scan_check.json``: the refined bases with their tuned ready poses
  on fresh states (1.5 min).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from planning import hitting_states
from pydrake.math import RigidTransform

from ttdrake.kinematics.planner import PlannerConfig, StrokePlanner, StrokeRequest
from ttdrake.kinematics.robot import Q_MAX, Q_MIN, Q_READY, build_robot_model
from ttdrake.kinematics.trajectory import JointState
from ttdrake.physics.table import TABLE_HEIGHT
from ttdrake.scenarios import SCENARIO_NAMES

PREDICTION_DELAY = 0.10  # s, as benchmarks/planning.py
STEPS_DEG = (6.0, 3.0, 1.5)
WORLDS = ("paper", "realistic")

States = dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]


def scenario_states(n: int, seed: int, worlds: tuple[str, ...] = WORLDS) -> States:
    """Per "world/scenario": (hit_state (n, 9), lead (n,), actions (n, 3)), as planning.py."""
    out = {}
    for world in worlds:
        for name in SCENARIO_NAMES:
            hit, t_flight, actions = hitting_states(name, n, seed, world)
            out[f"{world}/{name}"] = (hit, t_flight - PREDICTION_DELAY, actions)
    return out


def distinct_groups(states: States) -> dict[str, list[str]]:
    """Keys with identical hitting states, leads and actions, grouped: {first key: all keys}."""
    groups: dict[bytes, list[str]] = {}
    for key, arrays in states.items():
        groups.setdefault(b"".join(a.tobytes() for a in arrays), []).append(key)
    return {keys[0]: keys for keys in groups.values()}


def objective(fractions: dict[str, float]) -> float:
    """Smallest feasible fraction plus a tenth of the mean (over all world/scenario keys)."""
    values = np.array(list(fractions.values()))
    return float(values.min() + 0.1 * values.mean())


def feasible_fractions(
    planner: StrokePlanner,
    q_ready: np.ndarray,
    states: States,
    beat: float | None = None,
    order: list[str] | None = None,
) -> dict[str, float] | None:
    """Feasible fraction per key of strokes planned from ``q_ready`` at rest, with RSI started
    there. With ``beat``, None as soon as the objective cannot exceed it (groups in ``order``)."""
    planner.q_ready = np.asarray(q_ready, dtype=float).copy()
    planner.rsi_start = planner.q_ready.copy()
    start = JointState(planner.q_ready)
    groups = distinct_groups(states)
    order = list(groups) if order is None else [k for k in order if k in groups]
    n = {k: len(states[k][0]) for k in groups}
    ok = dict.fromkeys(groups, 0)
    done = dict.fromkeys(groups, 0)

    def upper_bound() -> float:
        ub = {}
        for first, keys in groups.items():
            for key in keys:
                ub[key] = (ok[first] + n[first] - done[first]) / n[first]
        return objective(ub)

    for first in order:
        hit, leads, actions = states[first]
        for i in range(len(hit)):
            request = StrokeRequest(hit[i, :3], hit[i, 3:6], actions[i], leads[i])
            feasible = planner.plan(request, start, 0.0).feasible
            ok[first] += feasible
            done[first] += 1
            if beat is not None and not feasible and upper_bound() <= beat + 1e-12:
                return None
    return {key: ok[first] / n[first] for first, keys in groups.items() for key in keys}


def _worst_first(fractions: dict[str, float]) -> list[str]:
    return sorted(fractions, key=lambda k: fractions[k])


def nested(fractions: dict[str, float]) -> dict[str, dict[str, float]]:
    """{"world/scenario": f} -> {world: {scenario: f}}."""
    out: dict[str, dict[str, float]] = {}
    for key, value in fractions.items():
        world, name = key.split("/")
        out.setdefault(world, {})[name] = value
    return out


def scan_base(
    base_x: float,
    base_z: float,
    n: int,
    seed: int,
    steps: tuple[float, ...],
    q_start: np.ndarray,
    worlds: tuple[str, ...],
) -> dict:
    """Tune the ready pose for one base position, from ``q_start`` (rad); returns its record."""
    tic = time.time()
    model = build_robot_model(RigidTransform(np.array([base_x, 0.0, base_z])))
    planner = StrokePlanner(model, PlannerConfig())
    states = scenario_states(n, seed, worlds)
    q = np.clip(np.asarray(q_start, dtype=float), Q_MIN, Q_MAX)
    start_fractions = feasible_fractions(planner, q, states)
    best = start_fractions
    score = objective(best)
    evaluations = 1
    for step in steps:
        improved = True
        while improved:
            improved = False
            for j in range(len(q)):
                for sign in (1.0, -1.0):
                    trial = q.copy()
                    trial[j] = np.clip(trial[j] + sign * np.deg2rad(step), Q_MIN[j], Q_MAX[j])
                    if np.allclose(trial, q):
                        continue
                    fractions = feasible_fractions(
                        planner, trial, states, beat=score, order=_worst_first(best)
                    )
                    evaluations += 1
                    if fractions is not None and objective(fractions) > score + 1e-12:
                        q, best, score, improved = trial, fractions, objective(fractions), True
                        print(
                            f"  base ({base_x:+.2f}, {base_z:+.2f}) step {step} deg: "
                            f"A{j + 1} -> {np.rad2deg(q[j]):.1f} deg, objective {score:.4f} "
                            f"(min {min(best.values()):.3f}, {time.time() - tic:.0f} s)",
                            flush=True,
                        )
                        break
    return {
        "base_x_m": base_x,
        "base_z_m": base_z,
        "q_start_deg": [round(float(v), 2) for v in np.rad2deg(q_start)],
        "pedestal_height_m": round(base_z + TABLE_HEIGHT, 3),
        "q_ready_rad": [round(float(v), 4) for v in q],
        "q_ready_deg": [round(float(v), 2) for v in np.rad2deg(q)],
        "feasible_fraction": nested(best),
        "feasible_fraction_min": min(best.values()),
        "worst": min(best, key=best.get),
        "objective": score,
        "start_objective": objective(start_fractions),
        "start_feasible_fraction_min": min(start_fractions.values()),
        "evaluations": evaluations,
        "seconds": round(time.time() - tic, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--x", nargs="+", type=float, default=[-0.78], help="A1 axis x_T (m)")
    parser.add_argument("--z", nargs="+", type=float, default=[-0.65], help="base plate z_T (m)")
    parser.add_argument("--balls", type=int, default=100, help="hitting states per scenario")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--worlds", nargs="+", choices=WORLDS, default=list(WORLDS))
    parser.add_argument(
        "--steps", nargs="*", type=float, default=list(STEPS_DEG), help="search steps (deg)"
    )
    parser.add_argument("--no-tune", action="store_true", help="keep the start pose (no search)")
    parser.add_argument(
        "--q-start-deg",
        nargs=6,
        type=float,
        default=None,
        help="ready pose to start the search from (deg; default Q_READY)",
    )
    parser.add_argument(
        "--start-from",
        type=Path,
        default=None,
        help="a scan's results file: start each base from its nearest base's tuned ready pose",
    )
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument(
        "--out", type=Path, default=Path(__file__).parent / "results" / "base_pose_scan.json"
    )
    args = parser.parse_args()
    tic = time.time()
    grid = [(x, z) for x in args.x for z in args.z]
    if any(z <= -TABLE_HEIGHT for _, z in grid):
        parser.error(f"a base plate at or below the floor (z_T {-TABLE_HEIGHT} m) has no pedestal")
    steps = () if args.no_tune else tuple(args.steps)
    q_start = Q_READY if args.q_start_deg is None else np.deg2rad(args.q_start_deg)
    previous = [] if args.start_from is None else json.loads(args.start_from.read_text())["records"]

    def start_for(x: float, z: float) -> np.ndarray:
        if not previous:
            return q_start
        near = min(previous, key=lambda r: (r["base_x_m"] - x) ** 2 + (r["base_z_m"] - z) ** 2)
        return np.asarray(near["q_ready_rad"])

    worlds = tuple(args.worlds)
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = [
            pool.submit(scan_base, x, z, args.balls, args.seed, steps, start_for(x, z), worlds)
            for x, z in grid
        ]
        records = []
        for fut in futures:
            rec = fut.result()
            records.append(rec)
            print(
                f"base ({rec['base_x_m']:+.2f}, {rec['base_z_m']:+.2f}): min "
                f"{rec['feasible_fraction_min']:.3f} ({rec['worst']}), objective "
                f"{rec['objective']:.4f}, q_ready {rec['q_ready_deg']} deg ({rec['seconds']} s)",
                flush=True,
            )
    records.sort(key=lambda r: -r["objective"])
    result = {
        "command": "python " + " ".join(sys.argv),
        "hitting_states_per_scenario": args.balls,
        "seed": args.seed,
        "worlds": list(worlds),
        "prediction_delay_s": PREDICTION_DELAY,
        "planner": {
            "roll_offsets_deg": list(PlannerConfig().roll_offsets_deg),
            "rsi_window_deg": float(np.rad2deg(PlannerConfig().rsi_window_rad)),
            "rsi_start": "the candidate ready pose",
        },
        "search_steps_deg": list(steps),
        "q_start": (
            f"the nearest base's tuned ready pose in {args.start_from.name}"
            if previous
            else [round(float(v), 2) for v in np.rad2deg(q_start)]
        ),
        "seconds": round(time.time() - tic, 1),
        "records": records,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
