"""Replay one played ball in Meshcat: what the robot saw, what it planned and what it did.

A ball's *trace* (:func:`episode_trace`, read from a :class:`ClosedLoop` right after
``run_episode`` played the ball, before the next one clears the loggers) holds the arrays the
episode log (``EpisodeResult``, one JSON line of scalars) does not: ``run_simulation`` writes one
per ball beside its ``episodes.jsonl``, ``traces/episode_0007.npz`` for ball 7 (ball numbers are
1-based, as ``ttdrake simulate`` prints them; the log's ``index`` is 0-based), atomically and
before the ball's log line, so every logged ball has its trace. Arrays (SI units, frame T, the
diagram clock):

- ``arm_t`` (n,), ``arm_q`` (n, 6): the measured joints (``arm.position_measured``), every
  control cycle (the logger's stamps moved back one cycle: its sample at t is the arm measured
  at the cycle before, as the episode monitor reads it);
- ``plan_q`` (n, 6): the planned joints at ``arm_t``, from the committed plan in force at each
  time (the axes follow the planned trajectory on the diagram clock); NaN before the ball's first
  plan. ``plan_t``, ``plan_t_start``, ``plan_t_hit`` (k,), ``plan_p_hit`` (k, 3): when each
  committed plan was made, took over and was to hit, and the racket's planned hit position;
  ``plan_X_hit`` (4, 4): the racket pose X_TR the plan in force at the hit aimed for;
- ``estimate_t`` (e,), ``estimate`` (e, 11): the estimator's ``ball_state`` every camera frame
  (valid flag, time, position, velocity, spin);
- ``decision_t`` (d,), ``decision_hit`` (d, 9), ``decision_action`` (d, 3): each time the policy
  ran, the predicted hitting state it acted on and its action;
- ``ball_p`` (n, 3): the true ball at ``arm_t`` (simulation only; NaN outside its log; absent on
  hardware).

:func:`write_replay` draws a trace as a self-contained HTML file: the robot cell's arm moving
with the measured joints (one animation frame per control cycle, so the frames are the
measured samples themselves), the true ball (orange), the estimated ball (blue, while tracked),
the predicted hit point of the latest decision (yellow), the racket's planned path (yellow line)
beside its measured one (grey), the planned racket at the hit (a yellow disc) and the goal disc
labelled with the logged outcome (``episode_label``). :func:`replay_episode` does it for ball K
of a run's log (what ``ttdrake replay`` runs).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
from pydrake.geometry import Cylinder, Meshcat, MeshcatAnimation, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix

from ttdrake.kinematics.robot import build_robot_model
from ttdrake.physics.table import BALL_RADIUS
from ttdrake.systems.closed_loop import ClosedLoop
from ttdrake.systems.episodes import EpisodeResult
from ttdrake.systems.loop_meshcat import (
    BALL,
    CAMERA_P,
    CAMERA_TARGET,
    ESTIMATE,
    HIT,
    OUTCOME_RGBA,
    ROOT,
    RecordedBall,
    episode_label,
    moving_links,
    write_page,
)

TRACES_DIR = "traces"
EPISODES_FILE = "episodes.jsonl"
PLANNED_PATH = f"{ROOT}/racket_planned_path"
MEASURED_PATH = f"{ROOT}/racket_measured_path"
BALL_PATH = f"{ROOT}/ball_path"
ESTIMATE_PATH = f"{ROOT}/estimated_track"
PLANNED_RACKET = f"{ROOT}/racket_planned_at_hit"
GOAL = f"{ROOT}/goal"
YELLOW = Rgba(1.0, 0.85, 0.0, 0.9)


class ReplayError(ValueError):
    """A ball that cannot be replayed: no log, no such ball in it, or no trace for it."""


def trace_path(run_dir: str | Path, index: int) -> Path:
    """Where the trace of the ball with 0-based ``index`` lies in a run's folder."""
    return Path(run_dir) / TRACES_DIR / f"episode_{index + 1:04d}.npz"


# ------------------------------------------------------------------------------ capture
def _log(log, context) -> tuple[np.ndarray, np.ndarray]:
    data = log.FindLog(context)
    return np.asarray(data.sample_times(), float), np.asarray(data.data(), float).T


def _planned_q(records, times: np.ndarray) -> np.ndarray:
    """The planned joints at ``times``: each time from the latest plan that took over by then."""
    q = np.full((len(times), 6), np.nan)
    for i, record in enumerate(records):
        t_next = records[i + 1].t_start if i + 1 < len(records) else np.inf
        sel = (times >= record.t_start - 1e-9) & (times < t_next - 1e-9)
        if sel.any():
            q[sel] = record.plan.trajectory.positions(times[sel])
    return q


def episode_trace(loop: ClosedLoop, result: EpisodeResult) -> dict[str, np.ndarray]:
    """The arrays of the module docstring for the ball ``loop`` has just played (call it after
    ``run_episode`` and before the next ball clears the loggers)."""
    ctx = loop.context
    times, q = _log(loop.arm_log, ctx)
    arm_t = times - loop.control_period_s
    planner, policy = loop.controller.planner, loop.controller.policy
    records = [r for r in planner.memory(planner.GetMyContextFromRoot(ctx)).records if r.feasible]
    decisions = policy.decisions(policy.GetMyContextFromRoot(ctx))
    est_t, est = _log(loop.estimate_log, ctx)
    trace = {
        "index": np.array(result.index),
        "t_launch": np.array(result.t_launch),
        "goal": np.asarray(result.goal, float),
        "period_s": np.array(loop.control_period_s),
        "arm_t": arm_t,
        "arm_q": q,
        "plan_q": _planned_q(records, arm_t),
        "plan_t": np.array([r.t for r in records]),
        "plan_t_start": np.array([r.t_start for r in records]),
        "plan_t_hit": np.array([r.t_hit for r in records]),
        "plan_p_hit": np.array([r.plan.target.X_TR.translation() for r in records]).reshape(-1, 3),
        "plan_X_hit": (
            records[-1].plan.target.X_TR.GetAsMatrix4() if records else np.full((4, 4), np.nan)
        ),
        "estimate_t": est_t,
        "estimate": est.astype(np.float32).reshape(-1, 11),
        "decision_t": np.array([d.t for d in decisions]),
        "decision_hit": np.array([d.hit_state for d in decisions]).reshape(-1, 9),
        "decision_action": np.array([d.action for d in decisions]).reshape(-1, 3),
    }
    if loop.truth_log is not None:
        truth_t, truth = _log(loop.truth_log, ctx)
        ball = np.full((len(arm_t), 3), np.nan)
        if truth_t.size:
            inside = (arm_t >= truth_t[0]) & (arm_t <= truth_t[-1])
            for j in range(3):
                ball[inside, j] = np.interp(arm_t[inside], truth_t, truth[:, j])
        trace["ball_p"] = ball.astype(np.float32)
    return trace


def write_trace(path: str | Path, trace: dict[str, np.ndarray]) -> Path:
    """Write a trace (compressed npz) atomically: a killed run leaves no torn trace."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as handle:
        np.savez_compressed(handle, **trace)
    tmp.replace(path)
    return path


def load_trace(path: str | Path) -> dict[str, np.ndarray]:
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


# ------------------------------------------------------------------------------ the log
def read_log(log: str | Path) -> tuple[Path, list[EpisodeResult]]:
    """The episode log (a run's folder or its ``episodes.jsonl``) and its balls; a torn last
    line (a killed run) is dropped."""
    path = Path(log)
    if path.is_dir():
        path = path / EPISODES_FILE
    if not path.is_file():
        raise ReplayError(f"no episode log at {path} (a `ttdrake simulate --out` folder holds one)")
    names = {f.name for f in dataclasses.fields(EpisodeResult)}
    lines = path.read_text().splitlines()
    results = []
    for n, line in enumerate(lines):
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            if n == len(lines) - 1:
                break  # the torn last line of a killed run
            raise ReplayError(f"{path}, line {n + 1}: not a JSON episode") from None
        results.append(EpisodeResult(**{k: v for k, v in record.items() if k in names}))
    return path, results


def load_episode(log: str | Path, episode: int) -> tuple[EpisodeResult, dict[str, np.ndarray]]:
    """Ball ``episode`` (1-based; negative counts from the end, -1 the last) of a run's log
    and its trace."""
    path, results = read_log(log)
    if not results:
        raise ReplayError(f"{path} holds no episode")
    k = episode if episode > 0 else len(results) + episode + 1
    by_ball = {r.index + 1: r for r in results}
    if episode == 0 or k not in by_ball:
        first, last = min(by_ball), max(by_ball)
        raise ReplayError(
            f"ball {episode} is not in {path}: it holds balls {first}..{last} "
            "(1-based; negative counts from the end)"
        )
    result = by_ball[k]
    trace_file = trace_path(path.parent, result.index)
    if not trace_file.is_file():
        raise ReplayError(
            f"ball {k} of {path} has no trace ({trace_file} is missing): the run was made "
            "without traces (run_simulation(traces=False) or an older ttdrake)"
        )
    trace = load_trace(trace_file)
    if int(trace["index"]) != result.index:
        raise ReplayError(f"{trace_file} is the trace of ball {int(trace['index']) + 1}, not {k}")
    return result, trace


# ------------------------------------------------------------------------------ drawing
def _line(meshcat: Meshcat, path: str, points: np.ndarray, rgba: Rgba, width: float) -> None:
    """A polyline through the finite rows of ``points``, broken where they are not (one
    Meshcat line per unbroken run, ``path/0``, ``path/1``, ...)."""
    ok = np.all(np.isfinite(points), axis=1)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(int), [0]])))
    for n, (a, b) in enumerate(zip(edges[::2], edges[1::2], strict=True)):
        if b - a >= 2:
            meshcat.SetLine(f"{path}/{n}", points[a:b].T.astype(float), width, rgba)


def _mm(value_m: float) -> str:
    return f"{1e3 * value_m:.1f} mm" if np.isfinite(value_m) else "n/a"


def write_replay(
    result: EpisodeResult,
    trace: dict[str, np.ndarray],
    path: str | Path,
    meshcat: Meshcat | None = None,
    title: str | None = None,
) -> Path:
    """One ball's trace as a self-contained Meshcat HTML file (see the module docstring).
    ``meshcat``: the server to draw in (its scene is cleared first; None: a new one)."""
    meshcat = meshcat if meshcat is not None else Meshcat()
    meshcat.Delete()
    meshcat.DeleteAddedControls()
    cell = build_robot_model(meshcat=meshcat)
    arm_t, arm_q = trace["arm_t"], trace["arm_q"]
    if len(arm_t) == 0:
        raise ReplayError(f"ball {result.index + 1}: the trace has no arm samples")
    period = float(trace["period_s"])
    plant, ctx = cell.plant, cell.plant_context
    plant.SetPositions(ctx, cell.robot, arm_q[0])
    cell.diagram.ForcedPublish(cell.diagram_context)  # loads the cell's geometry
    links = moving_links(cell, meshcat)
    meshcat.SetCameraPose(CAMERA_P, CAMERA_TARGET)
    animation = MeshcatAnimation(1.0 / period)
    t0 = float(arm_t[0])

    def frame(t: float) -> int:
        return int(round((t - t0) / period))

    racket = np.zeros((len(arm_q), 3))
    for k, q in enumerate(arm_q):  # frame k is the k-th measured sample
        plant.SetPositions(ctx, cell.robot, q)
        for body, link in links:
            animation.SetTransform(k, link, plant.EvalBodyPoseInWorld(ctx, body))
        racket[k] = cell.frame_R.CalcPoseInWorld(ctx).translation()
    planned = np.full((len(trace["plan_q"]), 3), np.nan)
    for k, q in enumerate(trace["plan_q"]):
        if np.all(np.isfinite(q)):
            planned[k] = cell.X_TR(q).translation()
    _line(meshcat, MEASURED_PATH, racket, Rgba(0.35, 0.35, 0.35, 1.0), 2.0)
    _line(meshcat, PLANNED_PATH, planned, YELLOW, 3.0)
    if np.all(np.isfinite(trace["plan_X_hit"])):
        X_TR = RigidTransform(trace["plan_X_hit"])
        disc = X_TR @ RigidTransform(RotationMatrix.MakeYRotation(np.pi / 2))  # z_disc = x_R
        meshcat.SetObject(PLANNED_RACKET, Cylinder(0.075, 0.006), Rgba(1.0, 0.85, 0.0, 0.35))
        meshcat.SetTransform(PLANNED_RACKET, disc)

    if "ball_p" in trace:  # the true ball (simulation)
        ball = trace["ball_p"].astype(float)
        meshcat.SetObject(BALL, Sphere(BALL_RADIUS), Rgba(1.0, 0.5, 0.0, 1.0))
        _line(meshcat, BALL_PATH, ball, Rgba(1.0, 0.5, 0.0, 0.6), 1.0)
        shown = None
        for k, p in enumerate(ball):
            ok = bool(np.all(np.isfinite(p)))
            if ok:
                animation.SetTransform(k, BALL, RigidTransform(p))
            if ok != shown:
                animation.SetProperty(k, BALL, "visible", ok)
                shown = ok

    est_t, est = trace["estimate_t"], trace["estimate"].astype(float)
    meshcat.SetObject(ESTIMATE, Sphere(0.02), Rgba(0.2, 0.4, 1.0, 0.45))
    animation.SetProperty(0, ESTIMATE, "visible", False)
    shown = False
    for t, e in zip(est_t, est, strict=True):
        k, ok = frame(t), bool(e[0] > 0.5)
        if ok:
            animation.SetTransform(k, ESTIMATE, RigidTransform(e[2:5]))
        if ok != shown:
            animation.SetProperty(k, ESTIMATE, "visible", ok)
            shown = ok
    tracked = np.where((est[:, :1] > 0.5), est[:, 2:5], np.nan) if len(est) else np.zeros((0, 3))
    _line(meshcat, ESTIMATE_PATH, tracked, Rgba(0.2, 0.4, 1.0, 0.6), 1.0)

    meshcat.SetObject(HIT, Sphere(0.03), Rgba(1.0, 0.9, 0.0, 0.6))
    animation.SetProperty(0, HIT, "visible", False)
    for t, hit in zip(trace["decision_t"], trace["decision_hit"], strict=True):
        animation.SetTransform(max(frame(t), 0), HIT, RigidTransform(hit[:3]))
        animation.SetProperty(max(frame(t), 0), HIT, "visible", True)

    outcome, label = episode_label(result)
    goal = f"{GOAL}/{label.replace('/', '|')[:120]}"
    meshcat.SetObject(goal, Cylinder(0.05, 0.004), OUTCOME_RGBA[outcome])
    meshcat.SetTransform(goal, RigidTransform([*result.goal[:2], 0.003]))

    t_end = float(arm_t[-1] - t0)
    numbers = (
        f"{result.decisions} decisions, {result.plans} plans; hit prediction error "
        f"{_mm(result.hit_prediction_error)}, racket tracking error at the hit "
        f"{_mm(result.racket_tracking_error)}"
    )
    caption = (
        "the arm with its measured joints and the true ball (orange); what the robot saw: the "
        "estimated ball (blue, while tracked); what it planned: the predicted hit point of its "
        "latest decision (yellow sphere), the racket's planned path (yellow line, beside its "
        "measured path in grey) and the planned racket at the hit (yellow disc). "
        f"{numbers}. The goal disc is green for a return, orange for a ball hit but not "
        "returned, red for a miss."
    )
    recorded = [RecordedBall(result.index, 0.0, t_end, outcome, label)]
    title = title or f"ttdrake replay: ball {result.index + 1}"
    return write_page(meshcat, animation, path, title, caption, recorded)


def replay_episode(
    log: str | Path, episode: int, out: str | Path, meshcat: Meshcat | None = None
) -> Path:
    """Ball ``episode`` (1-based, negative from the end) of a run's log as Meshcat HTML."""
    result, trace = load_episode(log, episode)
    return write_replay(result, trace, out, meshcat)


__all__ = [
    "ReplayError",
    "episode_trace",
    "load_episode",
    "load_trace",
    "read_log",
    "replay_episode",
    "trace_path",
    "write_replay",
    "write_trace",
]
