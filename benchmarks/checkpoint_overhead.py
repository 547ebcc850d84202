"""What kill-safety costs per ball in ``ttdrake learn``: the episode-log line and the checkpoint.

Plays the default ``ttdrake learn`` run (serve, paper bounces, no noise, model-prior critic,
AprgConfig's defaults: 100 critic steps per ball) and times, per episode, the episode itself
(act, execute, observe, train: ``ttdrake.learning.loop.play_episode``), appending its line to
the episode log (write, flush, fsync) and writing the checkpoint (the agent's ``state_dict``:
weights, optimiser states, replay buffer, generators; torch.save to a temporary file, fsync,
os.replace, folder fsync), in a temporary folder on the run's file system. Wall clock
(time.perf_counter): fsync waits for the disk, which no CPU clock sees. Writes
benchmarks/results/checkpoint_overhead.json: medians, 95th percentiles and maxima in ms, the
overhead as a fraction of the episode's own time, the checkpoint's size at the end and the load
average (the machine is shared).

    python benchmarks/checkpoint_overhead.py [--episodes 200] [--dir runs] [--out PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from ttdrake.learning.aprg import AprgAgent, AprgConfig
from ttdrake.learning.env import EnvConfig, make_problem
from ttdrake.learning.loop import play_episode
from ttdrake.learning.run_log import RunLog

RESULTS = Path(__file__).resolve().parent / "results" / "checkpoint_overhead.json"


def stats_ms(seconds: list[float]) -> dict[str, float]:
    ms = 1000.0 * np.asarray(seconds)
    return {
        "median_ms": float(np.median(ms)),
        "p95_ms": float(np.percentile(ms, 95)),
        "max_ms": float(ms.max()),
        "mean_ms": float(ms.mean()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--dir", default="runs", help="folder on the file system to measure")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    torch.set_num_threads(1)
    problem = make_problem(EnvConfig())
    agent = AprgAgent(AprgConfig(critic_prior=True, seed=0))
    play, line, ckpt = [], [], []
    load_before = os.getloadavg()
    Path(args.dir).mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=args.dir) as folder, RunLog(folder) as log:
        log.start(resume=False, identity={"benchmark": "checkpoint_overhead"})
        for i in range(args.episodes):
            t0 = time.perf_counter()
            record = play_episode(problem, agent, 1000, i)
            t1 = time.perf_counter()
            log.append(record)
            t2 = time.perf_counter()
            log.checkpoint({"agent": agent.state_dict(), "seconds": t2}, next_episode=i + 1)
            t3 = time.perf_counter()
            play.append(t1 - t0)
            line.append(t2 - t1)
            ckpt.append(t3 - t2)
        size = log.checkpoint_path.stat().st_size
    overhead = np.asarray(line) + np.asarray(ckpt)
    result = {
        "episodes": args.episodes,
        "config": "ttdrake learn's default: serve, paper bounces, no noise, model-prior critic",
        "episode": stats_ms(play),
        "log_line": stats_ms(line),
        "checkpoint": stats_ms(ckpt),
        "overhead_per_episode": stats_ms(list(overhead)),
        "overhead_fraction_of_episode_time": float(overhead.sum() / np.sum(play)),
        "checkpoint_bytes_at_end": int(size),
        "loadavg_before_after": [list(load_before), list(os.getloadavg())],
        "file_system_of": str(Path(args.dir).resolve()),
        "note": "wall clock on a shared 2-core VM; fsync'd to the run folder's file system",
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
