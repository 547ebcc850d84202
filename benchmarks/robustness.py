"""Learning that never gets stuck, judged by the worst seed: 30 fresh seeds per configuration.

``python benchmarks/robustness.py`` (from the repository root) runs the ``ttdrake learn``
learning run (one-step env, 200 balls, ``AprgConfig`` defaults; the agent seeded by the seed,
the balls by seed + ``ttdrake.learning.loop.BALL_SEED_OFFSET``, exactly as the command does) on
the seeds 1000-1029, which are neither the evaluation seeds (100-104) nor the tuning seeds
(0-4), for four configurations:

- ``serve/paper/prior``: the ``ttdrake learn`` default (model-prior critic, paper bounces);
- ``serve/paper/paper_critic``: the paper's critic (``--paper-critic``);
- ``serve/realistic/prior``: the realistic bounce laws;
- ``recorded_rallies/paper/prior``: the recorded rallies (needs the recorded data:
  ``$TTDRAKE_DATA_DIR`` or ``../shared/data``; without it the configuration is skipped, with its
  reason printed, except under ``CI=true``).

It writes ``benchmarks/results/robustness.json``: per configuration ``{"seeds",
"median_last50_error_mm", "worst_last50_error_mm", "stuck_seeds", "per_seed"}``, where a seed is
stuck when its mean goal error over balls 151-200 is above 100 mm or fewer than 80 % of those
balls were returned, ``stuck_seeds`` counts them, and ``per_seed`` holds lists aligned with
``seeds``: ``last50_error_mm``, ``last50_return_rate``, ``collapse_warnings`` (balls after which
``ttdrake learn``'s progress line would warn of a collapse) and ``wall_s``. The targets (the
learning issue): no stuck seed anywhere, and the worst seed within 3 x the median for the two
paper-world serve configurations; the script prints them, met or not.

Runs go to ``--workers`` (default 2: both cores) processes, one torch thread each. Every finished
run is appended to ``robustness_runs.jsonl`` beside the output (flushed), with the agent config it
played, and a rerun of the same command skips the runs found there for the same agent config, so
a killed benchmark loses at most the runs in flight and a changed default replays its
configuration.
``--seeds``, ``--episodes``, ``--configs`` and ``--out`` serve trials.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
SEEDS = list(range(1000, 1030))
EPISODES = 200
LAST = 50
STUCK_ERROR_MM = 100.0
STUCK_RETURN_RATE = 0.8
WORST_OVER_MEDIAN = 3.0  # target for the paper-world serve configurations
CONFIGS = {
    # name: (scenario, bounce, model-prior critic)
    "serve/paper/prior": ("serve", "paper", True),
    "serve/paper/paper_critic": ("serve", "paper", False),
    "serve/realistic/prior": ("serve", "realistic", True),
    "recorded_rallies/paper/prior": ("recorded_rallies", "paper", True),
}
RATIO_TARGETS = ("serve/paper/prior", "serve/paper/paper_critic")


def one_run(name: str, seed: int, episodes: int) -> dict:
    """One ``ttdrake learn`` run (its defaults, no recording, no files) -> its figures."""
    import torch

    from ttdrake.learning.aprg import AprgAgent
    from ttdrake.learning.env import EnvConfig, make_problem
    from ttdrake.learning.loop import (
        BALL_SEED_OFFSET,
        collapsed,
        learn_agent_config,
        run_learning,
    )

    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    scenario, bounce, prior = CONFIGS[name]
    config = learn_agent_config(paper_critic=not prior, seed=seed)  # as `ttdrake learn`
    problem = make_problem(EnvConfig(scenario=scenario, bounce=bounce, noise="none"))
    warnings = []

    def progress(i: int, hist) -> None:
        if collapsed(hist.returned, config.warmup):
            warnings.append(i + 1)

    start = time.perf_counter()
    agent = AprgAgent(config)
    hist = run_learning(problem, agent, episodes, seed=seed + BALL_SEED_OFFSET, progress=progress)
    last = hist.last(min(LAST, episodes))
    return {
        "config": name,
        "seed": seed,
        "episodes": episodes,
        "agent": dataclasses.asdict(config),
        "last50_error_mm": 1000.0 * float(last["mean_goal_error"]),
        "last50_return_rate": float(last["return_rate"]),
        "collapse_warnings": len(warnings),
        "wall_s": time.perf_counter() - start,
    }


def same_agent(run: dict) -> bool:
    """Whether a stored run played the agent its configuration and seed play now: its stored
    config read as an AprgConfig (a field added since takes its default, as an agent file's
    does) equals today's."""
    from ttdrake.learning.aprg import AprgConfig
    from ttdrake.learning.loop import learn_agent_config

    if run.get("config") not in CONFIGS or "agent" not in run:
        return False
    prior = CONFIGS[run["config"]][2]
    return AprgConfig(**run["agent"]) == learn_agent_config(
        paper_critic=not prior, seed=run["seed"]
    )


def summarise(runs: list[dict], seeds: list[int]) -> dict:
    """The issue's keys for one configuration's runs."""
    by_seed = {r["seed"]: r for r in runs}
    rows = [by_seed[s] for s in seeds]
    err = np.array([r["last50_error_mm"] for r in rows])
    rate = np.array([r["last50_return_rate"] for r in rows])
    stuck = (err > STUCK_ERROR_MM) | (rate < STUCK_RETURN_RATE)
    return {
        "seeds": seeds,
        "median_last50_error_mm": float(np.median(err)),
        "worst_last50_error_mm": float(np.max(err)),
        "stuck_seeds": int(np.sum(stuck)),
        "per_seed": {
            "last50_error_mm": err.tolist(),
            "last50_return_rate": rate.tolist(),
            "collapse_warnings": [r["collapse_warnings"] for r in rows],
            "wall_s": [r["wall_s"] for r in rows],
        },
    }


def recorded_data_reason() -> str | None:
    """Why the recorded-rallies configuration cannot run here, or None when it can."""
    from ttdrake.scenarios.recorded import default_rallies_path

    path = default_rallies_path()
    return None if path.exists() else f"recorded data not found at {path}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seeds", type=int, nargs="+", default=SEEDS)
    parser.add_argument("--episodes", type=int, default=EPISODES)
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    parser.add_argument("--out", type=Path, default=RESULTS / "robustness.json")
    args = parser.parse_args(argv)
    from ttdrake.learning.run_log import resume_records

    configs = list(args.configs)
    if "recorded_rallies/paper/prior" in configs:
        reason = recorded_data_reason()
        if reason is not None:
            if os.environ.get("CI") == "true":
                raise SystemExit(f"robustness: {reason} (required under CI)")
            print(f"skipping recorded_rallies/paper/prior: {reason}", flush=True)
            configs.remove("recorded_rallies/paper/prior")

    log_path = args.out.with_name(args.out.stem + "_runs.jsonl")
    done: dict[tuple[str, int], dict] = {}
    for r in resume_records(log_path):  # a run whose line a kill cut is played again
        # reused only for the same agent (a changed default replays the configuration)
        if r.get("episodes") == args.episodes and same_agent(r):
            done[(r["config"], r["seed"])] = r
    jobs = [(c, s) for c in configs for s in args.seeds if (c, s) not in done]
    print(
        f"{len(configs)} configurations x {len(args.seeds)} seeds x {args.episodes} balls: "
        f"{len(jobs)} runs to play ({len(done)} found in {log_path.name}), "
        f"{args.workers} workers",
        flush=True,
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with open(log_path, "a") as log, ProcessPoolExecutor(args.workers) as pool:
        futures = {pool.submit(one_run, c, s, args.episodes): (c, s) for c, s in jobs}
        for k, future in enumerate(as_completed(futures), 1):
            r = future.result()
            done[(r["config"], r["seed"])] = r
            log.write(json.dumps(r) + "\n")
            log.flush()
            flag = ""
            if r["last50_error_mm"] > STUCK_ERROR_MM or r["last50_return_rate"] < STUCK_RETURN_RATE:
                flag = "  <- STUCK"
            print(
                f"[{k:3d}/{len(jobs)} {time.perf_counter() - start:6.0f} s] {r['config']:30s} "
                f"seed {r['seed']}: {r['last50_error_mm']:7.1f} mm, "
                f"returned {100 * r['last50_return_rate']:3.0f}%{flag}",
                flush=True,
            )

    results = {
        c: summarise([r for (cc, _), r in done.items() if cc == c], list(args.seeds))
        for c in configs
    }
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    met = True
    for c, res in results.items():
        ratio = res["worst_last50_error_mm"] / res["median_last50_error_mm"]
        ok = res["stuck_seeds"] == 0 and (c not in RATIO_TARGETS or ratio <= WORST_OVER_MEDIAN)
        met &= ok
        print(
            f"{c:30s} median {res['median_last50_error_mm']:6.1f} mm, worst "
            f"{res['worst_last50_error_mm']:7.1f} mm ({ratio:.1f} x median), stuck "
            f"{res['stuck_seeds']}: {'met' if ok else 'NOT met'}"
        )
    print(f"targets {'met' if met else 'NOT met'}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
