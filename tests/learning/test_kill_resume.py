"""Kill-safe learning: a run killed (kill -9) at random points and resumed ends bit for bit as
the run that was never stopped, for ``ttdrake learn`` and for ``run_learning``."""

import subprocess
import sys

import numpy as np
import torch
from kill_points import assert_same_agent, kill_at_random_points, log_lines

from ttdrake.learning.aprg import AprgAgent, AprgConfig
from ttdrake.learning.env import EnvConfig, make_problem
from ttdrake.learning.loop import run_learning
from ttdrake.learning.run_log import encode_record, read_log

BALLS = 12
LEARN = [
    sys.executable,
    "-m",
    "ttdrake.cli",
    "learn",
    "--episodes",
    str(BALLS),
    "--seed",
    "7",
    "--record",
    "0",
    "--set",
    "warmup=4",
    "--set",
    "critic_steps=5",
    "--set",
    "actor_steps=3",
]


def test_ttdrake_learn_killed_at_random_points_resumes_to_the_uninterrupted_run(tmp_path):
    ref, run = tmp_path / "ref", tmp_path / "run"
    # The uninterrupted run, on the other core while the killed one is played.
    reference = subprocess.Popen(
        [*LEARN, "--out", str(ref)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    # Four runs killed: at start-up, then 1 to 3 balls past the last kill (tests/kill_points.py).
    rng = np.random.default_rng(2021)
    killed_at = kill_at_random_points(
        [*LEARN, "--out", str(run), "--resume"], run, rng, kills=4, max_step=3, max_delay_s=0.15
    )
    assert killed_at[-1] < BALLS  # every kill fell mid-run
    assert reference.wait(timeout=300) == 0, reference.stderr.read().decode()
    reference.stderr.close()
    # The last resume runs to the end; beside it, a resume of the finished reference with other
    # settings, which must be refused before anything in that folder is written.
    ref_files = {f.name: f.read_bytes() for f in ref.iterdir()}
    other = subprocess.Popen(
        [*LEARN, "--out", str(ref), "--resume", "--set", "critic_steps=6"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    final = subprocess.run(
        [*LEARN, "--out", str(run), "--resume"], capture_output=True, text=True, timeout=300
    )
    assert final.returncode == 0, final.stderr
    assert "resuming after ball" in final.stdout and "mean goal error" in final.stdout
    _, err = other.communicate(timeout=300)
    assert other.returncode != 0 and "another run (agent.critic_steps: 5 there, 6 now)" in err
    assert {f.name: f.read_bytes() for f in ref.iterdir()} == ref_files

    log = (run / "episodes.jsonl").read_bytes()
    assert log == ref_files["episodes.jsonl"]  # the episode log, byte for byte
    records, _, torn = read_log(run / "episodes.jsonl")
    assert [r["episode"] for r in records] == list(range(BALLS)) and not torn
    a = torch.load(run / "agent.pt", weights_only=False)
    b = torch.load(ref / "agent.pt", weights_only=False)
    assert_same_agent(a, b, BALLS)
    assert AprgAgent.load(run / "agent.pt").episodes_seen == BALLS


def small_config() -> AprgConfig:
    return AprgConfig(seed=3, critic_prior=True, warmup=3, critic_steps=8, actor_steps=4)


class Crash(Exception):
    pass


def test_resume_from_a_sparse_checkpoint_replays_the_lost_balls_exactly(tmp_path):
    """Checkpoints every 4 balls: a crash after ball 7 (log: 7 lines, checkpoint after 4, a
    torn line) resumes at ball 5 and plays 5-7 again to the same lines, then on to 10."""
    problem = make_problem(EnvConfig(scenario="serve"))
    whole = run_learning(problem, AprgAgent(small_config()), 10, 11, run_dir=tmp_path / "ref")

    def crash_after_7(i, hist):
        if i == 6:
            raise Crash

    run = tmp_path / "run"
    try:
        run_learning(
            problem,
            AprgAgent(small_config()),
            10,
            11,
            progress=crash_after_7,
            run_dir=run,
            checkpoint_every=4,
        )
    except Crash:
        pass
    with open(run / "episodes.jsonl", "ab") as f:
        f.write(encode_record({"episode": 7, "goal_error": 0.5})[:20])
    assert log_lines(run) == 7
    played = []
    agent = AprgAgent(small_config())
    resumed = run_learning(
        problem,
        agent,
        10,
        11,
        progress=lambda i, h: played.append(i),
        run_dir=run,
        resume=True,
        checkpoint_every=4,
    )
    assert played == [4, 5, 6, 7, 8, 9]
    assert (run / "episodes.jsonl").read_bytes() == (
        tmp_path / "ref" / "episodes.jsonl"
    ).read_bytes()
    assert resumed.goal_error == whole.goal_error and resumed.action == whole.action
    ref_agent = torch.load(tmp_path / "ref" / "checkpoint.pt", weights_only=False)["state"]["agent"]
    mine = agent.state_dict()
    for net in ("critic", "actor"):
        for name, value in ref_agent[net].items():
            assert torch.equal(value, mine[net][name]), (net, name)
