"""Kill-safe closed loop: ``ttdrake simulate`` killed (kill -9) at random points and resumed
ends as the run that was never stopped: the same episode log (but for the fields measured on the
wall and thread clocks, ``TIMING_FIELDS``) and the same agent, bit for bit."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from kill_points import assert_same_agent, kill_at_random_points

from ttdrake.estimation.camera_model import default_stereo_rig
from ttdrake.learning.aprg import AprgAgent
from ttdrake.learning.run_log import read_log
from ttdrake.systems.closed_loop import build_simulated_loop
from ttdrake.systems.episodes import TIMING_FIELDS, EpisodeResult
from ttdrake.systems.sim_plant import SimPlantConfig
from ttdrake.systems.simulate_run import default_agent_config

BALLS = 6
SIMULATE = [
    sys.executable,
    "-m",
    "ttdrake.cli",
    "simulate",
    "--episodes",
    str(BALLS),
    "--seed",
    "4",
    "--no-record",
]


def untimed(folder) -> list[str]:
    records, _, torn = read_log(folder / "episodes.jsonl")
    assert not torn
    return [json.dumps({k: v for k, v in r.items() if k not in TIMING_FIELDS}) for r in records]


def test_ttdrake_simulate_killed_at_random_points_resumes_to_the_uninterrupted_run(tmp_path):
    ref, run = tmp_path / "ref", tmp_path / "run"
    reference = subprocess.Popen(
        [*SIMULATE, "--out", str(ref)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    # Three runs killed: at start-up, then 1 or 2 balls past the last kill plus up to 0.8 s
    # (a ball takes about 1 s here; tests/kill_points.py).
    rng = np.random.default_rng(2026)
    killed_at = kill_at_random_points(
        [*SIMULATE, "--out", str(run), "--resume"],
        run,
        rng,
        kills=3,
        max_step=2,
        max_delay_s=0.8,
        timeout_s=240.0,
    )
    assert killed_at[-1] < BALLS  # every kill fell mid-run
    assert reference.wait(timeout=600) == 0, reference.stderr.read().decode()
    reference.stderr.close()
    # A resume of the finished reference with another setting is refused before anything in
    # that folder is written; the killed run's last resume plays on to the end.
    ref_files = {f.name: f.read_bytes() for f in ref.iterdir() if f.is_file()}
    other = subprocess.run(
        [*SIMULATE, "--out", str(ref), "--resume", "--gap", "0.6"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert other.returncode == 2 and "another run (gap_s: 0.5 there, 0.6 now)" in other.stderr
    assert {f.name: f.read_bytes() for f in ref.iterdir() if f.is_file()} == ref_files
    final = subprocess.run(
        [*SIMULATE, "--out", str(run), "--resume"], capture_output=True, text=True, timeout=600
    )
    assert final.returncode == 0, final.stderr
    assert "resuming after ball" in final.stdout and "mean goal error" in final.stdout

    assert untimed(run) == untimed(ref)
    assert [json.loads(x)["index"] for x in untimed(run)] == list(range(BALLS))
    a, b = AprgAgent.load(run / "agent.pt"), AprgAgent.load(ref / "agent.pt")
    learned = sum(r["learned"] for r in read_log(ref / "episodes.jsonl")[0])
    assert learned > 0
    # weights, optimiser states, buffer and generators; one observation per learned ball
    assert_same_agent(a.state_dict(), b.state_dict(), learned)
    summary = json.loads((run / "summary.json").read_text())
    assert summary["episodes"] == BALLS
    assert (
        summary["last50_error_mm"]
        == json.loads((ref / "summary.json").read_text())["last50_error_mm"]
    )


def test_a_snapshot_of_another_diagram_is_refused():
    rig = default_stereo_rig(640, 512)
    agent = AprgAgent(default_agent_config(0))
    loop = build_simulated_loop(agent, SimPlantConfig(world="paper", cameras="fast", rig=rig))
    snap = loop.snapshot()
    assert len(snap["discrete"]) > 0 and len(snap["abstract"]) > 0
    loop.restore(snap)  # its own snapshot fits
    wrong = dict(snap, discrete=[*snap["discrete"][:-1], np.zeros(1)])
    with pytest.raises(ValueError, match="does not fit this diagram"):
        loop.restore(wrong)
    swapped = dict(snap, abstract=list(reversed(snap["abstract"])))
    with pytest.raises(ValueError, match="abstract state 0 of the snapshot is a"):
        loop.restore(swapped)


def test_an_episode_log_line_reads_back_as_the_same_result():
    r = EpisodeResult(index=3, goal=[2.0, 0.0], t_launch=1.5, accepted=True, reason="")
    again = EpisodeResult.from_json(json.loads(json.dumps(r.to_json())))
    assert json.dumps(again.to_json()) == json.dumps(r.to_json())  # NaNs included
    with pytest.raises(ValueError, match="not EpisodeResult fields"):
        EpisodeResult.from_json({**r.to_json(), "speed": 1.0})
