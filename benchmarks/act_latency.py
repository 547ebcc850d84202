"""Inference latency of the agent's act() on one CPU core: APRG (post-optimised) and PRG.

On the robot, act() runs once per new hit prediction while the ball is in flight, so its
latency eats into the time the arm has to move. Each agent is first trained on 200 balls of the
serve scenario (so the networks have their real sizes and weights), then act() is timed, one
hitting state per call, on fresh hitting states with exploration off. Cases:

- ``aprg``, ``prg``: AprgConfig's defaults (30 post-optimisation steps; PRG: none).
- ``aprg_tuned``: the Optuna-tuned configuration (ttdrake/learning/tuned/aprg.json, 18 steps)
  with the paper's critic.
- ``aprg_tuned_prior``: the same with the model-prior critic (critic_prior=True), the default
  of ``ttdrake learn`` and benchmarks/closed_loop.py.

Wall clock (time.perf_counter) and this thread's CPU time (time.thread_time) are both recorded:
on a shared machine the wall clock includes time other processes held the core, the thread CPU
time does not. The load average before and after the timing goes into the results. Writes
benchmarks/results/act_latency.json.

    python benchmarks/act_latency.py [--calls 300] [--episodes 200] [--out PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch

from ttdrake.learning.aprg import AprgAgent, AprgConfig
from ttdrake.learning.loop import run_learning
from ttdrake.learning.problem import OneStepProblem
from ttdrake.learning.tuned import aprg_config, tuned_config
from ttdrake.scenarios import make_scenario

RESULTS = Path(__file__).resolve().parent / "results" / "act_latency.json"


def time_calls(agent: AprgAgent, states: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """(calls, 2): wall-clock and thread-CPU milliseconds of each act() call."""
    ms = np.empty((len(states), 2))
    for i, (s, g) in enumerate(zip(states, goals, strict=True)):
        t0, c0 = time.perf_counter(), time.thread_time()
        agent.act(s, g, explore=False)
        ms[i] = 1000.0 * (time.perf_counter() - t0), 1000.0 * (time.thread_time() - c0)
    return ms


def summary(ms: np.ndarray, cfg: AprgConfig) -> dict[str, float | int | bool]:
    wall, cpu = ms[:, 0], ms[:, 1]
    return {
        "act_ms_median": float(np.median(wall)),
        "act_ms_p95": float(np.percentile(wall, 95)),
        "act_ms_p99": float(np.percentile(wall, 99)),
        "act_ms_max": float(wall.max()),
        "cpu_ms_median": float(np.median(cpu)),
        "cpu_ms_p95": float(np.percentile(cpu, 95)),
        "cpu_ms_p99": float(np.percentile(cpu, 99)),
        "cpu_ms_max": float(cpu.max()),
        "post_opt_steps": cfg.post_opt_steps,
        "critic_prior": cfg.critic_prior,
        "ensemble": cfg.ensemble,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=300)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    torch.set_num_threads(1)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    problem = OneStepProblem(make_scenario("serve"))
    config = AprgConfig(seed=0)
    tuned = aprg_config("aprg", tuned_config("aprg"), seed=0)
    trained = {
        "default": config,
        "tuned": tuned,
        "tuned_prior": replace(tuned, critic_prior=True),
    }
    agents = {}
    for name, cfg in trained.items():
        agents[name] = AprgAgent(cfg)
        run_learning(problem, agents[name], args.episodes, seed=1)
    cases = {  # case: (trained agent, configuration it acts with)
        "aprg": ("default", config),
        "prg": ("default", replace(config, post_opt_steps=0)),
        "aprg_tuned": ("tuned", trained["tuned"]),
        "aprg_tuned_prior": ("tuned_prior", trained["tuned_prior"]),
    }
    eps = problem.sample(np.random.default_rng(2), args.calls, start_index=args.episodes)
    load_start = os.getloadavg()
    results = {}
    for name, (which, cfg) in cases.items():
        agent = agents[which]
        agent.config = cfg
        time_calls(agent, eps.observed_state[:20], eps.goal[:20])  # warm up
        ms = time_calls(agent, eps.observed_state, eps.goal)
        results[name] = summary(ms, cfg)
        r = results[name]
        print(
            f"{name}: wall median {r['act_ms_median']:.2f} ms, p99 {r['act_ms_p99']:.2f} ms; "
            f"thread CPU median {r['cpu_ms_median']:.2f} ms, p99 {r['cpu_ms_p99']:.2f} ms"
        )
    payload = {
        "calls": args.calls,
        "threads": 1,
        "trained_episodes": args.episodes,
        "config": asdict(config),
        "configs": {name: asdict(cfg) for name, (_, cfg) in cases.items()},
        "results": results,
        "load_average_1_5_15_min": {"before": load_start, "after": os.getloadavg()},
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "note": "one core (sched_setaffinity), torch.set_num_threads(1), shared 2-core machine "
        "(other jobs ran: see the load average); act_ms_* wall clock, cpu_ms_* thread CPU time",
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(payload, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
