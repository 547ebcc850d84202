"""Meshcat for the closed loop: a live view while it runs and a recording of chosen episodes,
showing what the simulated arm and ball did beside what the controller believed.

:class:`LoopMeshcat` follows a :class:`~ttdrake.systems.closed_loop.ClosedLoop` on the simulated
plant through a Simulator monitor (a per-step publish hook), every 1/64 s of simulated time:

- the arm: the simulated arm's ``arm.positions`` (the joint values the plant's SceneGraph poses
  its links from, interpolated between the 4 ms cycles) put into a copy of the robot cell
  (``build_robot_model``: the same model files, KR6, racket, pedestal, table, net, floor) whose
  MeshcatVisualizer draws it;
- the ball: ``BallFlight``'s true state (``ball.state_truth``);
- what the controller believed: the estimator's ``ball_state`` (a blue sphere where the tracker
  thinks the ball is, hidden while it has no track) and the hit predictor's ``hit_state`` (a
  yellow sphere at the predicted hit point), the goal (a disc on the table).

Why a copy of the cell and not the plant's own MeshcatVisualizer (``build_simulated_plant(...,
meshcat=)``): that one publishes on its own 1/64 s period on every ball, and its frames are
stamped with the diagram clock, so balls 1 and 200 would lie minutes apart in one animation.
Here nothing is published for a ball that is neither recorded nor watched live, and the
recording is this object's own ``MeshcatAnimation`` in which the recorded balls lie back to
back, each from its launch to the landing of its return, with a short pause between them.

Each recorded ball gets a label, written from its :class:`EpisodeResult` after it was played, so
it says what happened, never what was hoped: the outcome (returned with its distance to the
goal, hit but not returned, missed) and the stroke (accepted, re-planned at the nearest
executable action, rejected with the planner's reason, none). The label is the name of a disc at
the goal, coloured by the outcome, in the scene tree under ``/ttdrake/episodes`` and visible only
during its ball, and a line of the legend the HTML file carries (``write_html``).
"""

from __future__ import annotations

import html
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.geometry import Cylinder, Meshcat, MeshcatAnimation, Rgba, Sphere
from pydrake.math import RigidTransform
from pydrake.systems.framework import Context, EventStatus

from ttdrake.kinematics.robot import build_robot_model
from ttdrake.physics.table import BALL_RADIUS
from ttdrake.systems.closed_loop import ClosedLoop
from ttdrake.systems.episodes import EpisodeResult

FPS = 64.0  #: frames per second of simulated time, live and recorded
PAUSE_S = 0.5  #: s of recording between two recorded balls
ROOT = "/ttdrake"
BALL = f"{ROOT}/ball"
ESTIMATE = f"{ROOT}/estimated_ball"  #: the estimator's ball_state
HIT = f"{ROOT}/predicted_hit"  #: the hit predictor's hit_state
EPISODES = f"{ROOT}/episodes"
CELL_PREFIX = "/drake/visualizer"  #: where the cell's MeshcatVisualizer draws (its default)
PLAYING = f"{ROOT}/goal"  #: the goal of the ball being played (live view)
#: disc colour of each outcome
OUTCOME_RGBA = {
    "returned": Rgba(0.1, 0.75, 0.2, 0.9),
    "not returned": Rgba(0.95, 0.55, 0.1, 0.9),
    "missed": Rgba(0.85, 0.1, 0.1, 0.9),
}
#: the camera of the HTML file: behind and beside the robot, looking down the table (m, frame T)
CAMERA_P = np.array([-1.2, -2.3, 1.0])
CAMERA_TARGET = np.array([0.6, 0.0, -0.1])


#: The legend follows the animation (the ball on show in bold); a URL ending in ``#t=1.5``
#: opens the recording paused at 1.5 s. Meshcat's page loads its commands asynchronously: wait
#: for the animation.
LEGEND_SCRIPT = """
(function () {
  function start() {
    var a = window.viewer && viewer.animator;
    if (!a || !a.actions || a.actions.length === 0) { setTimeout(start, 50); return; }
    var m = /t=([0-9.]+)/.exec(window.location.hash);
    if (m) { a.pause(); a.seek(parseFloat(m[1])); a.display_progress(parseFloat(m[1])); }
    var items = document.querySelectorAll("#ttdrake-legend li");
    setInterval(function () {
      var t = a.actions[0].time;
      items.forEach(function (li) {
        var on = t >= parseFloat(li.dataset.start) && t <= parseFloat(li.dataset.end);
        li.style.fontWeight = on ? "bold" : "normal";
      });
    }, 100);
  }
  start();
})();
"""


def episode_label(r: EpisodeResult) -> tuple[str, str]:
    """(outcome, text) of a played ball, from its result only (true outcome, planner verdict)."""
    if not r.hit:
        outcome = "missed"
        what = "missed: the racket did not meet the ball"
    elif r.returned:
        outcome = "returned"
        what = f"returned, {1e3 * r.goal_error:.0f} mm from the goal"
    else:
        outcome = "not returned"
        x, y = r.landing
        what = f"hit, not returned (crossed the table's plane at x, y = {x:.2f}, {y:.2f} m)"
    if not r.stroked:
        stroke = f"no stroke: {r.reason}" if r.reason else "no stroke"
        if r.plans and r.reason:
            stroke = f"no stroke: rejected ({r.reason})"
    elif not r.accepted:
        stroke = f"final stroke rejected ({r.reason}); the arm swung its earlier plan"
    elif r.fallback:
        stroke = "stroke re-planned at the nearest executable action"
    else:
        stroke = "stroke accepted"
    return outcome, f"ball {r.index + 1}: {what}; {stroke}"


def _path_name(text: str, limit: int = 120) -> str:
    """``text`` as one Meshcat path element (no '/'), shortened to ``limit`` characters."""
    name = text.replace("/", "|").strip()
    return name if len(name) <= limit else name[: limit - 3] + "..."


@dataclass
class RecordedBall:
    """One recorded ball: where it lies in the recording (s) and its label."""

    index: int
    t_start: float
    t_end: float
    outcome: str = ""
    label: str = ""


def moving_links(cell, meshcat: Meshcat) -> list[tuple[object, str]]:
    """(body, Meshcat path) of the arm's and the racket's bodies of a robot cell
    (``build_robot_model(meshcat=)``, published once), as its MeshcatVisualizer names them (its
    prefix, then the SceneGraph frame name with '::' as '/'); each path is checked to exist."""
    plant = cell.plant
    instances = {cell.robot, cell.frame_R.body().model_instance()}
    links = []
    for instance in sorted(instances):
        for index in plant.GetBodyIndices(instance):
            body = plant.get_body(index)
            if not plant.GetVisualGeometriesForBody(body):
                continue
            name = f"{plant.GetModelInstanceName(instance)}/{body.name()}"
            path = f"{CELL_PREFIX}/{name}"
            if not meshcat.HasPath(path):
                raise RuntimeError(f"the cell's visualizer has no {path}")
            links.append((body, path))
    return links


def write_page(
    meshcat: Meshcat,
    animation: MeshcatAnimation,
    path: str | Path,
    title: str,
    caption: str,
    recorded: list[RecordedBall],
) -> Path:
    """Meshcat's scene with ``animation`` as one self-contained HTML file, with a legend: the
    title, a caption (what the colours mean; HTML) and one line per recorded ball."""
    animation.set_autoplay(True)
    animation.set_loop_mode(MeshcatAnimation.LoopMode.kLoopRepeat)
    meshcat.SetAnimation(animation)
    page = meshcat.StaticHtml()
    lines = "".join(
        f'<li data-start="{r.t_start:.3f}" data-end="{r.t_end:.3f}" '
        f'data-outcome="{r.outcome}">{r.t_start:5.1f}-{r.t_end:5.1f} s: '
        f"{html.escape(r.label)}</li>"
        for r in recorded
    )
    legend = (
        '<div id="ttdrake-legend" style="position:absolute;left:8px;bottom:8px;'
        "max-width:48%;padding:6px 10px;background:rgba(255,255,255,0.85);"
        'font:12px sans-serif;z-index:10">'
        f"<b>{html.escape(title)}</b>: {caption} Press play in the Animations panel.<ul>"
        f"{lines}</ul></div><script>{LEGEND_SCRIPT}</script>"
    )
    if "</body>" not in page:
        raise RuntimeError("Meshcat's StaticHtml has no </body>: cannot add the legend")
    page = page.replace("</body>", legend + "</body>", 1)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(page)
    return path


class LoopMeshcat:
    """Live view and recording of a simulated ClosedLoop (see the module docstring).

    Call :meth:`begin` before a ball is played (``record``: into the recording) and
    :meth:`end` with its result; :meth:`write_html` at the end. ``live``: show every ball in
    the browser as it is played (each then costs the publishing); otherwise only the recorded
    ones are drawn, into the recording only. The recording is this object's own
    ``MeshcatAnimation`` (``animation``), handed to Meshcat when the file is written.
    """

    def __init__(self, loop: ClosedLoop, meshcat: Meshcat, live: bool = False) -> None:
        if loop.sim is None:
            raise ValueError("LoopMeshcat needs a loop on the simulated plant")
        self.loop, self.meshcat, self.live = loop, meshcat, live
        self.animation = MeshcatAnimation(FPS)
        self.recorded: list[RecordedBall] = []
        self.cell = build_robot_model(meshcat=meshcat)
        perception = loop.controller.perception
        self._estimator, self._predictor = perception["estimator"], perception["hit_predictor"]
        self._current: RecordedBall | None = None
        self._t_launch = 0.0
        self._next_frame = -np.inf
        self._shown: dict[str, bool] = {}
        self._live_label = ""
        meshcat.SetObject(BALL, Sphere(BALL_RADIUS), Rgba(1.0, 0.5, 0.0, 1.0))
        meshcat.SetObject(ESTIMATE, Sphere(0.02), Rgba(0.2, 0.4, 1.0, 0.45))
        meshcat.SetObject(HIT, Sphere(0.03), Rgba(1.0, 0.9, 0.0, 0.6))
        meshcat.SetCameraPose(CAMERA_P, CAMERA_TARGET)
        self._set_arm(np.asarray(loop.sim.config.q_start))
        self.cell.diagram.ForcedPublish(self.cell.diagram_context)  # loads the cell's geometry
        self._links = self._moving_links()

    def _moving_links(self) -> list[tuple[object, str]]:
        return moving_links(self.cell, self.meshcat)

    # ---------------------------------------------------------------------------- per ball
    def begin(self, index: int, goal: np.ndarray, record: bool) -> None:
        """A ball is about to be launched (the loop's clock is at its launch)."""
        self._t_launch = self.loop.time
        self._next_frame = -np.inf
        self._current = None
        if self._live_label:
            self.meshcat.Delete(self._live_label)
            self._live_label = ""
        if not (record or self.live):
            return
        if record:
            t0 = self.recorded[-1].t_end + PAUSE_S if self.recorded else 0.0
            self._current = RecordedBall(index, t0, t0)
            for path in (ESTIMATE, HIT):  # no track yet
                self._set_visible(path, False, force=True)
        if self.live:  # the goal while the ball is played (its label comes at its end)
            self.meshcat.SetObject(PLAYING, Cylinder(0.05, 0.004), Rgba(0.6, 0.6, 0.6, 0.9))
            self.meshcat.SetTransform(PLAYING, RigidTransform([*goal[:2], 0.003]))
        self.loop.simulator.set_monitor(self._monitor)
        self._publish(self.loop.context, force=True)

    def end(self, result: EpisodeResult) -> None:
        """The ball has been played (and scored): label it."""
        if self._current is None and not self.live:
            return
        self.loop.simulator.clear_monitor()
        self._publish(self.loop.context, force=True)
        outcome, text = episode_label(result)
        path = f"{EPISODES}/{_path_name(text)}"
        if self.live:
            self.meshcat.Delete(PLAYING)
        self.meshcat.SetObject(path, Cylinder(0.05, 0.004), OUTCOME_RGBA[outcome])
        self.meshcat.SetTransform(path, RigidTransform([*result.goal[:2], 0.003]))
        if self._current is None:  # live only: the label stays until the next ball
            self._live_label = path
            return
        rec = self._current
        rec.t_end, rec.outcome, rec.label = self._rec_time(self.loop.time), outcome, text
        # visible during its own ball only; hidden in the scene at rest
        self.animation.SetProperty(0, path, "visible", False)
        self.animation.SetProperty(self._frame(rec.t_start), path, "visible", True)
        self.animation.SetProperty(self._frame(rec.t_end + 0.5 * PAUSE_S), path, "visible", False)
        if self.live:
            self._live_label = path  # shown live until the next ball, then hidden
        else:
            self.meshcat.SetProperty(path, "visible", False)
        self.recorded.append(rec)
        self._current = None

    # ------------------------------------------------------------------------------ frames
    def _rec_time(self, t: float) -> float:
        return self._current.t_start + (t - self._t_launch)

    @staticmethod
    def _frame(t_rec: float) -> int:
        return int(round(t_rec * FPS))

    def _monitor(self, root: Context) -> EventStatus:
        if root.get_time() >= self._next_frame - 1e-9:
            self._publish(root)
        return EventStatus.DidNothing()

    def _publish(self, root: Context, force: bool = False) -> None:
        """One frame: the arm, the true ball and the controller's markers, at diagram time t."""
        t = root.get_time()
        if not force:
            self._next_frame = self._t_launch + (np.floor((t - self._t_launch) * FPS) + 1) / FPS
        sim = self.loop.sim
        frame = self._frame(self._rec_time(t)) if self._current is not None else None
        self._set_arm(
            sim.arm.GetOutputPort("arm.positions").Eval(sim.arm.GetMyContextFromRoot(root))
        )
        if self.live:
            self.cell.diagram.ForcedPublish(self.cell.diagram_context)
        if frame is not None:
            plant, ctx = self.cell.plant, self.cell.plant_context
            for body, path in self._links:
                self.animation.SetTransform(frame, path, plant.EvalBodyPoseInWorld(ctx, body))
        self._pose(BALL, sim.ball_truth(root)[:3], frame)
        est = self._estimator.GetOutputPort("ball_state").Eval(
            self._estimator.GetMyContextFromRoot(root)
        )
        self._marker(ESTIMATE, est[0] > 0.5, est[2:5], frame)
        hit = self._predictor.GetOutputPort("hit_state").Eval(
            self._predictor.GetMyContextFromRoot(root)
        )
        self._marker(HIT, hit[0] > 0.5, hit[2:5], frame)

    def _set_arm(self, q: np.ndarray) -> None:
        self.cell.plant.SetPositions(self.cell.plant_context, self.cell.robot, q)

    def _pose(self, path: str, p: np.ndarray, frame: int | None) -> None:
        if self.live:
            self.meshcat.SetTransform(path, RigidTransform(p))
        if frame is not None:
            self.animation.SetTransform(frame, path, RigidTransform(p))

    def _marker(self, path: str, valid: bool, p: np.ndarray, frame: int | None) -> None:
        if valid:
            self._pose(path, p, frame)
        self._set_visible(path, bool(valid), frame)

    def _set_visible(self, path: str, visible: bool, frame: int | None = None, force=False):
        if frame is None and self._current is not None:
            frame = self._frame(self._current.t_start)
        if not force and self._shown.get(path) == visible:
            return
        self._shown[path] = visible
        if self.live:
            self.meshcat.SetProperty(path, "visible", visible)
        if frame is not None:
            self.animation.SetProperty(frame, path, "visible", visible)

    # ------------------------------------------------------------------------------ output
    def write_html(self, path: str | Path, title: str = "ttdrake simulate") -> Path:
        """The recording as one self-contained HTML file, with the legend of its balls."""
        caption = (
            "the simulated arm and the true ball (orange); what the controller believed: the "
            "estimated ball (blue), the predicted hit point (yellow); the goal disc is green "
            "for a return, orange for a ball hit but not returned, red for a miss."
        )
        return write_page(self.meshcat, self.animation, path, title, caption, self.recorded)


__all__ = ["FPS", "LoopMeshcat", "RecordedBall", "episode_label", "moving_links", "write_page"]
