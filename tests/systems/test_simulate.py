"""``run_simulation`` and its recording: a stroke the planner rejects is shown rejected, with
the planner's reason, and the ball it did not play flies past; recording a ball does not change
what happens to it; the labels say what the episode result says."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from meshcat_html import animation, object_paths
from pydrake.geometry import Meshcat

from ttdrake.kinematics.planner import PlannerConfig
from ttdrake.physics.table import HIT_PLANE_X
from ttdrake.systems.controller import ControllerConfig
from ttdrake.systems.episodes import EpisodeResult
from ttdrake.systems.loop_meshcat import episode_label
from ttdrake.systems.sim_plant import SimPlantConfig
from ttdrake.systems.simulate_run import run_simulation, summarise

TIMING = ("frame_cpu_ms", "decision_cpu_ms", "committed_decision_cpu_ms", "wall_s", "train_s")


def _run(out, episodes, record=(), **kw):
    torch.set_num_threads(1)
    return run_simulation(
        out,
        episodes,
        plant_config=SimPlantConfig(world="paper", seed=0),
        record_episodes=record,
        record_path=(out / "strokes.html") if record else None,
        **kw,
    )


def test_a_rejected_stroke_is_shown_rejected_and_the_ball_flies_past(tmp_path):
    # The arm slowed tenfold cannot make any stroke in time, and without the fallback to the
    # nearest executable action every request is rejected: no stroke, the ball is missed.
    slow = ControllerConfig(model="paper", planner=PlannerConfig(time_scale=0.1), fallback=False)
    run = _run(tmp_path, 1, record=[0], controller_config=slow)
    (r,) = run.results
    assert r.plans >= 1 and not r.stroked and not r.hit and not r.learned
    assert r.reason
    page = (tmp_path / "strokes.html").read_text()
    (label,) = [p for p in object_paths(page) if p.startswith("/ttdrake/episodes/")]
    assert "missed" in label and "no stroke: rejected (" in label
    assert r.reason[:40].replace("/", "|") in label
    assert 'data-outcome="missed"' in page
    tracks = animation(page)
    ball = np.array([v for _, v in tracks["/ttdrake/ball"]["position"]])
    assert ball[:, 0].min() < HIT_PLANE_X - 0.3  # it flew past the hitting plane
    assert np.all(np.diff(ball[ball[:, 2] > -1.0][:, 0]) < 0.0)  # and never came back
    # the arm never left the ready pose
    racket = np.array([v for _, v in tracks["/drake/visualizer/racket/racket"]["position"]])
    assert np.ptp(racket, axis=0).max() < 1e-3
    assert run.summary["miss_fraction"] == 1.0 and run.summary["accepted_fraction"] == 0.0


def test_watching_and_recording_do_not_change_what_happens(tmp_path):
    meshcat = Meshcat()
    recorded = _run(tmp_path / "a", 2, record=[1], meshcat=meshcat, live=True).results
    assert meshcat.HasPath("/ttdrake/ball") and meshcat.HasPath("/drake/visualizer/racket")
    plain = _run(tmp_path / "b", 2).results
    for a, b in zip(recorded, plain, strict=True):
        da, db = a.to_json(), b.to_json()
        for key in TIMING:
            da.pop(key), db.pop(key)
        assert json.dumps(da, sort_keys=True) == json.dumps(db, sort_keys=True)
    lines = (tmp_path / "b" / "episodes.jsonl").read_text().splitlines()
    assert [json.loads(x)["goal_error"] for x in lines] == [r.goal_error for r in plain]


def _result(**kw) -> EpisodeResult:
    return EpisodeResult(index=4, goal=[2.0, 0.0], t_launch=0.0, **kw)


def test_labels_say_what_the_result_says():
    outcome, text = episode_label(
        _result(hit=True, returned=True, stroked=True, accepted=True, goal_error=0.0734)
    )
    assert outcome == "returned"
    assert text == "ball 5: returned, 73 mm from the goal; stroke accepted"
    outcome, text = episode_label(
        _result(hit=True, stroked=True, accepted=False, reason="joint limit", landing=[1.2, 0.1])
    )
    assert outcome == "not returned" and "returned," not in text
    assert "final stroke rejected (joint limit)" in text and "1.20, 0.10" in text
    outcome, text = episode_label(_result(plans=2, reason="too late"))
    assert outcome == "missed" and "no stroke: rejected (too late)" in text
    outcome, text = episode_label(_result(reason="no decision: the ball was never predicted"))
    assert outcome == "missed" and "no stroke: no decision" in text


def test_summary_figures_over_the_last_fifty():
    results = [
        _result(hit=True, returned=i % 2 == 0, accepted=True, goal_error=0.001 * i)
        for i in range(60)
    ]
    s = summarise(results)
    assert s["last50_balls"] == 50
    assert s["last50_error_mm"] == pytest.approx(np.mean(np.arange(10, 60)))
    assert s["last50_return_rate"] == 0.5 and s["miss_fraction"] == 0.0
    assert summarise(results[:3])["last50_error_mm"] == pytest.approx(1.0)
