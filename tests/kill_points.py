"""A test helper (not a test): kill -9 a command at random points of its episode log.

``kill_at_random_points`` starts ``command`` (a run that takes ``--resume``, writing its
``episodes.jsonl`` into ``run``) again and again and SIGKILLs it: once while it starts up
(nothing written yet, or at its first ball on a machine that starts faster than the drawn
delay), then each time ``steps`` balls past the previous kill's log plus a random phase of the
next ball (mid-episode, mid-line, mid-checkpoint: wherever it falls). The phase is a fraction of
the ball time measured while waiting, not a fixed delay, so the kill falls inside the run however
fast the machine plays its balls. A resumed run first cuts its log back to its checkpoint, so
reaching the target means it logged a ball of its own. Returns the log's line count after each
kill (0 first). ``assert_same_agent`` compares the agents such runs end with."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import torch


def log_lines(folder: Path) -> int:
    path = folder / "episodes.jsonl"
    return path.read_bytes().count(b"\n") if path.exists() else 0


def kill_at_random_points(
    command: list[str],
    run: Path,
    rng: np.random.Generator,
    kills: int,
    max_step: int,
    max_delay_s: float,
    timeout_s: float = 120.0,
) -> list[int]:
    startup_s = float(rng.uniform(0.5, 2.0))
    steps = rng.integers(1, max_step + 1, kills - 1)
    delays = rng.uniform(0.0, max_delay_s, kills - 1)
    killed_at = [0]
    for k in range(kills):
        proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        if k == 0:
            end = time.monotonic() + startup_s
            while time.monotonic() < end and log_lines(run) == 0 and proc.poll() is None:
                time.sleep(0.002)
        else:
            deadline = time.monotonic() + timeout_s
            lines, t_line, ball_s = log_lines(run), None, None
            while lines < killed_at[-1] + steps[k - 1] and proc.poll() is None:
                assert time.monotonic() < deadline, "the run did not reach its kill point"
                time.sleep(0.002)
                now, seen = time.monotonic(), log_lines(run)
                if seen > lines:  # a ball logged: the time since the previous one is a ball's
                    if t_line is not None:
                        ball_s = (now - t_line) / (seen - lines)
                    lines, t_line = seen, now
            phase = delays[k - 1] / max_delay_s  # in [0, 1)
            # one ball seen since the wait began: its time is unknown, stay near the line
            time.sleep(phase * min(max_delay_s, ball_s if ball_s is not None else 0.02))
        assert proc.poll() is None, proc.stderr.read().decode()  # still running: a real kill
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait() == -signal.SIGKILL
        proc.stderr.close()
        killed_at.append(log_lines(run))
    return killed_at


def assert_same_agent(a: dict, b: dict, episodes: int) -> None:
    """Every tensor of the weights and the optimiser states, the buffer and the counters."""
    for net in ("critic", "actor"):
        assert a[net].keys() == b[net].keys()
        for name in a[net]:
            assert torch.equal(a[net][name], b[net][name]), (net, name)
    for opt in ("critic_opt", "actor_opt"):
        for k, state in a[opt]["state"].items():
            for name, value in state.items():
                assert torch.equal(value, b[opt]["state"][k][name]), (opt, k, name)
    for field, value in a["buffer"].items():
        np.testing.assert_array_equal(value, b["buffer"][field])
    assert a["episodes_seen"] == b["episodes_seen"] == episodes
    assert a["rngs"] == b["rngs"]
