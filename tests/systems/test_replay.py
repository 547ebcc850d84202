"""``ttdrake replay``: a 2-ball simulate run's traces, and ball 1 drawn from them in Meshcat.

The HTML's animation is decoded (``meshcat_html``) and compared with the trace: the arm's links
are the robot model's forward kinematics of the trace's measured joints, frame for frame, the
balls are the trace's true and estimated balls; the trace itself agrees with the episode log
(the racket tracking error and the hit prediction recomputed from it). Missing logs, balls and
traces are clear errors.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from meshcat_html import animation, object_paths
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RotationMatrix

from ttdrake.cli import main
from ttdrake.kinematics.robot import build_robot_model
from ttdrake.systems.loop_meshcat import BALL, CELL_PREFIX, ESTIMATE, HIT, episode_label
from ttdrake.systems.replay import (
    PLANNED_RACKET,
    ReplayError,
    load_episode,
    load_trace,
    read_log,
    replay_episode,
    trace_path,
)
from ttdrake.systems.sim_plant import SimPlantConfig
from ttdrake.systems.simulate_run import run_simulation


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay_run")
    run_simulation(out, 2, plant_config=SimPlantConfig(world="paper", seed=1), seed=1)
    return out


@pytest.fixture(scope="module")
def replayed(run_dir):
    path = replay_episode(run_dir, 1, run_dir / "ep.html")
    page = path.read_text()
    return page, animation(page), load_trace(trace_path(run_dir, 0))


def test_every_logged_ball_has_its_trace(run_dir):
    _, results = read_log(run_dir)
    assert [r.index for r in results] == [0, 1]
    for r in results:
        trace = load_trace(trace_path(run_dir, r.index))
        assert int(trace["index"]) == r.index
        np.testing.assert_array_equal(trace["goal"], r.goal)
        n = len(trace["arm_t"])
        assert trace["arm_q"].shape == (n, 6) and trace["plan_q"].shape == (n, 6)
        assert trace["ball_p"].shape == (n, 3)
        # one sample per control cycle, from the launch to the landing of the return
        np.testing.assert_allclose(np.diff(trace["arm_t"]), float(trace["period_s"]), atol=1e-9)
        assert trace["arm_t"][-1] - trace["arm_t"][0] == pytest.approx(r.sim_s, abs=0.02)
        assert len(trace["decision_t"]) == r.decisions
        assert len(trace["plan_t"]) >= 1  # committed plans
    assert not list((run_dir / "traces").glob("*.tmp"))


def test_the_trace_agrees_with_the_log(run_dir):
    result, trace = load_episode(run_dir, 1)
    model = build_robot_model(with_table=False)
    t_hit = float(trace["plan_t_hit"][-1])
    q_hit = np.array([np.interp(t_hit, trace["arm_t"], trace["arm_q"][:, j]) for j in range(6)])
    p_plan = trace["plan_X_hit"][:3, 3]
    error = np.linalg.norm(model.X_TR(q_hit).translation() - p_plan)
    assert error == pytest.approx(result.racket_tracking_error, abs=1e-9)
    # the measured arm followed the plan: at the hit the planned and measured joints agree
    q_plan = np.array([np.interp(t_hit, trace["arm_t"], trace["plan_q"][:, j]) for j in range(6)])
    assert np.abs(q_plan - q_hit).max() < 0.01  # rad
    np.testing.assert_allclose(trace["plan_p_hit"][-1], p_plan)
    # the true ball at the planned hit time is where the executed decision predicted it, within
    # a prediction's error: that decision comes before the swing starts, 0.3-0.4 s before the
    # hit (the controller's commit_at_swing; the closed loop's median is 13 mm)
    ball = trace["ball_p"].astype(float)
    p_ball = np.array([np.interp(t_hit, trace["arm_t"], ball[:, j]) for j in range(3)])
    assert np.linalg.norm(p_ball - np.asarray(result.observed_state[:3])) < 0.03  # m
    assert result.hit and np.isfinite(result.goal_error)


def test_the_animation_holds_the_measured_arm_path(replayed):
    _, anim, trace = replayed
    model = build_robot_model()
    plant, ctx = model.plant, model.plant_context
    period = float(trace["period_s"])
    links = {p: tracks for p, tracks in anim.items() if p.startswith(CELL_PREFIX)}
    names = {p.rsplit("/", 1)[-1] for p in links}
    assert {f"link_{i}" for i in range(1, 7)} <= names and "racket" in names
    q = trace["arm_q"]
    for path, tracks in links.items():
        instance, body_name = path[len(CELL_PREFIX) + 1 :].split("/")
        body = plant.GetBodyByName(body_name, plant.GetModelInstanceByName(instance))
        times = np.array([t for t, _ in tracks["position"]])
        assert len(times) == len(q)  # one frame per measured sample
        np.testing.assert_allclose(times, period * np.arange(len(q)), atol=1e-9)
        for k, ((_, p), (_, quat)) in enumerate(
            zip(tracks["position"], tracks["quaternion"], strict=True)
        ):
            plant.SetPositions(ctx, model.robot, q[k])
            X = plant.EvalBodyPoseInWorld(ctx, body)
            np.testing.assert_allclose(p, X.translation(), atol=1e-9)
            x, y, z, w = quat
            R = RotationMatrix(Quaternion(w, x, y, z)).matrix()
            np.testing.assert_allclose(R, X.rotation().matrix(), atol=1e-9)
    # the arm swung: the racket's flange moved by more than 10 cm through the stroke
    racket = np.array([p for _, p in links[f"{CELL_PREFIX}/racket/racket"]["position"]])
    assert np.ptp(racket, axis=0).max() > 0.1


def test_the_animation_holds_the_true_and_estimated_balls(run_dir, replayed):
    page, anim, trace = replayed
    period, t0 = float(trace["period_s"]), float(trace["arm_t"][0])
    ball = trace["ball_p"].astype(float)
    shown = {round(t / period): p for t, p in anim[BALL]["position"]}
    finite = np.flatnonzero(np.all(np.isfinite(ball), axis=1))
    assert sorted(shown) == finite.tolist()
    for k in finite:
        np.testing.assert_allclose(shown[k], ball[k], atol=1e-6)
    est_t, est = trace["estimate_t"], trace["estimate"].astype(float)
    valid = est[:, 0] > 0.5
    assert valid.sum() > 50
    drawn = {round(t / period): p for t, p in anim[ESTIMATE]["position"]}
    expected = {
        round((t - t0) / period): e[2:5] for t, e in zip(est_t[valid], est[valid], strict=True)
    }
    assert drawn.keys() == expected.keys()
    for k, p in expected.items():
        np.testing.assert_allclose(drawn[k], p, atol=1e-6)
    hits = [p for _, p in anim[HIT]["position"]]
    np.testing.assert_allclose(hits, trace["decision_hit"][:, :3], atol=1e-9)
    paths = object_paths(page)
    assert PLANNED_RACKET in paths
    assert any(p.startswith("/ttdrake/racket_planned_path/") for p in paths)
    label = episode_label(read_log(run_dir)[1][0])[1]
    assert f"/ttdrake/goal/{label}" in paths  # the logged outcome, never a hoped-for one


def test_missing_balls_logs_and_traces_are_clear_errors(run_dir, tmp_path, capsys):
    for k in (3, 0, -3):
        with pytest.raises(ReplayError, match=r"ball -?\d is not in .*balls 1\.\.2"):
            load_episode(run_dir, k)
    assert load_episode(run_dir, -1)[0].index == 1
    with pytest.raises(ReplayError, match="no episode log at"):
        load_episode(tmp_path / "nowhere", 1)
    assert main(["replay", str(run_dir), "--episode", "5", "--out", str(tmp_path / "x.html")]) == 2
    assert "ball 5 is not in" in capsys.readouterr().err
    assert not (tmp_path / "x.html").exists()
    # a copy of the log without the traces, and with a torn last line (a killed run)
    lines = (run_dir / "episodes.jsonl").read_text().splitlines()
    (tmp_path / "episodes.jsonl").write_text(lines[0] + "\n" + lines[1][:40])
    assert [r.index for r in read_log(tmp_path)[1]] == [0]
    with pytest.raises(ReplayError, match="has no trace"):
        load_episode(tmp_path / "episodes.jsonl", 1)
    json.loads(lines[1])  # the real log's line is whole


def test_the_command_writes_the_replay(run_dir, tmp_path, capsys):
    out = tmp_path / "ep2.html"
    log = str(run_dir / "episodes.jsonl")
    assert main(["replay", log, "--episode", "-1", "--out", str(out)]) == 0
    assert "ball 2 of" in capsys.readouterr().out
    anim = animation(out.read_text())
    assert len(anim[f"{CELL_PREFIX}/racket/racket"]["position"]) == len(
        load_trace(trace_path(run_dir, 1))["arm_q"]
    )
