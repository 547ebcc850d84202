"""APRG and PRG on every scenario under the robot noise profile, beside the paper's robot table.

For each scenario and method: the agent learns for 200 balls (30 warm-up) under the "robot" noise
profile (estimation noise on the hitting state, execution noise on the racket), and the error to
the goal over the last 50 balls is reported as in the paper's Table (total, |x|, |y| in mm; hit
and return rates), next to the paper's real-robot figures and the scenario's fixed-action noise
floor (the landing spread of one fixed action under the same noise). APRG is ``AprgConfig``'s
defaults with the model-prior critic (``--paper-critic``: the paper's); PRG is the same without
the post-optimisation (``post_opt_steps = 0``). Writes benchmarks/results/robot_scenarios.json
and .md (after every scenario, so a killed run keeps what it finished).

    python benchmarks/robot_scenarios.py [--seeds 3] [--methods aprg prg] [--scenarios ...]
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"

# FACTS.md, the paper's real robot: error to goal over the last 50 of 200 balls (mm), rates.
PAPER = {
    "serve": {"goal": [2000, 0], "error": 136, "x": 114, "y": 47, "hit": 1.00, "return": 1.00},
    "serve_i_play": {
        "goal": [2400, 0],
        "error": 269,
        "x": 243,
        "y": 78,
        "hit": 0.98,
        "return": 0.96,
    },
    "serve_v_play": {
        "goal": [2400, 0],
        "error": 329,
        "x": 177,
        "y": 126,
        "hit": 1.00,
        "return": 0.88,
    },
    "serve_x_play": {
        "goal": "[2200, -300] / [2200, 300]",
        "error": 393,
        "x": 282,
        "y": 238,
        "hit": 0.98,
        "return": 0.92,
    },
    "machine_fixed": {
        "goal": [2400, 0],
        "error": 118,
        "x": 85,
        "y": 63,
        "hit": 0.98,
        "return": 0.98,
    },
    "machine_oscillating": {
        "goal": [2400, 0],
        "error": 209,
        "x": 172,
        "y": 88,
        "hit": 0.98,
        "return": 0.88,
    },
}


def run_one(scenario: str, method: str, seed: int, episodes: int, critic_prior: bool) -> dict:
    import torch

    from ttdrake.learning.aprg import AprgAgent
    from ttdrake.learning.loop import run_learning
    from ttdrake.learning.problem import OneStepProblem
    from ttdrake.learning.tuned import aprg_config
    from ttdrake.scenarios import make_scenario
    from ttdrake.scenarios.noise import noise_profile

    torch.set_num_threads(1)
    problem = OneStepProblem(make_scenario(scenario), noise=noise_profile("robot"))
    config = aprg_config(method, {"critic_prior": critic_prior}, seed)  # prg: no post-opt
    hist = run_learning(problem, AprgAgent(config), episodes, seed=1000 + seed)
    land = np.asarray(hist.landing)[-50:]
    goal = np.asarray(hist.goal)[-50:]
    return {
        "error_mm": 1000.0 * float(np.mean(hist.goal_error[-50:])),
        "x_mm": 1000.0 * float(np.mean(np.abs(goal[:, 0] - land[:, 0]))),
        "y_mm": 1000.0 * float(np.mean(np.abs(goal[:, 1] - land[:, 1]))),
        "hit_rate": float(np.mean(hist.hit[-50:])),
        "return_rate": float(np.mean(hist.returned[-50:])),
        "seconds": hist.seconds,
        "config": asdict(config),
    }


def noise_floor(scenario: str, seed: int) -> float:
    from ttdrake.scenarios import make_scenario
    from ttdrake.scenarios.noise import noise_profile
    from ttdrake.scenarios.spread import fixed_action_spread

    rng = np.random.default_rng(seed)
    return 1000.0 * fixed_action_spread(
        make_scenario(scenario), None, 200, rng, noise=noise_profile("robot")
    )


def main() -> None:
    from ttdrake.scenarios import SCENARIO_NAMES

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--paper-critic", action="store_true", help="the paper's critic instead of the model prior"
    )
    parser.add_argument("--scenarios", nargs="*", default=list(SCENARIO_NAMES))
    parser.add_argument("--methods", nargs="*", default=["aprg", "prg"], choices=["aprg", "prg"])
    args = parser.parse_args()
    t0 = time.time()
    payload = {
        "episodes": args.episodes,
        "seeds": args.seeds,
        "evaluation_seeds": [100 + k for k in range(args.seeds)],
        "noise": "robot",
        "critic": "paper" if args.paper_critic else "model prior",
        "methods": args.methods,
        "metric": "last 50 of the episodes: mean distance to goal, mean |dx|, mean |dy| (mm)",
        "scenarios": {},
    }
    table = payload["scenarios"]
    with ProcessPoolExecutor(args.workers) as pool:
        floors = {s: pool.submit(noise_floor, s, 7) for s in args.scenarios}
        futures = {
            (s, m, k): pool.submit(run_one, s, m, 100 + k, args.episodes, not args.paper_critic)
            for s in args.scenarios
            for m in args.methods
            for k in range(args.seeds)
        }
        for s in args.scenarios:
            floor = floors[s].result()
            entry = {"fixed_action_floor_mm": floor, "paper": PAPER.get(s), "methods": {}}
            for m in args.methods:
                runs = [futures[(s, m, k)].result() for k in range(args.seeds)]
                keys = ("error_mm", "x_mm", "y_mm", "hit_rate", "return_rate")
                row = {k: float(np.mean([r[k] for r in runs])) for k in keys}
                row["per_seed_error_mm"] = [r["error_mm"] for r in runs]
                row["error_over_floor"] = row["error_mm"] / floor
                row["config"] = runs[0]["config"]
                entry["methods"][m] = row
                print(
                    f"{s:22s} {m:5s} error {row['error_mm']:6.1f} mm  floor {floor:6.1f} mm  "
                    f"ratio {row['error_over_floor']:.2f}  return {row['return_rate']:.2f}",
                    flush=True,
                )
            table[s] = entry
            payload["wall_s"] = time.time() - t0
            (RESULTS / "robot_scenarios.json").write_text(json.dumps(payload, indent=2) + "\n")
    lines = [
        "| scenario | method | error mm | x | y | hit | return | floor mm | error / floor | "
        "paper error | paper x | paper y | paper hit | paper return |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s, entry in table.items():
        p = entry["paper"] or {}
        paper = (
            f"{p['error']} | {p['x']} | {p['y']} | {100 * p['hit']:.0f}% | {100 * p['return']:.0f}%"
            if p
            else "- | - | - | - | -"
        )
        for m, r in entry["methods"].items():
            lines.append(
                f"| {s} | {m.upper()} | {r['error_mm']:.0f} | {r['x_mm']:.0f} | {r['y_mm']:.0f} | "
                f"{100 * r['hit_rate']:.0f}% | {100 * r['return_rate']:.0f}% | "
                f"{entry['fixed_action_floor_mm']:.0f} | {r['error_over_floor']:.2f} | {paper} |"
            )
    (RESULTS / "robot_scenarios.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
