"""Camera videos of a simulated serve: balls for the hardware plant without a ball machine.

The hardware plant's cameras (``ttdrake.hardware.camera_driver.StereoCameraDriver``) replay
video files as readily as they read live cameras. :func:`render_serve_videos` flies one ball of
a scenario with the world's physics (``ttdrake.physics.simulate.trajectories``) and renders it
as each camera of a rig sees it (``SceneRenderer``: the table scene and the ball), into lossless
FFV1 AVI files, frame k at k / fps s: the ball leaves the server ``lead_s`` into the videos and
the videos end ``tail_s`` after it crossed the hitting plane. No racket is in the videos, so
the ball flies on past the robot whatever the arm does; the controller sees, predicts, decides
and plans exactly as it would for a real serve.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ttdrake.estimation.camera_model import StereoRig
from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.simulate import trajectories
from ttdrake.scenarios import make_scenario
from ttdrake.systems.camera_sim import HIDDEN, SceneRenderer
from ttdrake.systems.closed_loop import BallDraw


@dataclass(frozen=True)
class ServeVideos:
    """The rendered videos and the truth about their ball (SI units, frame T)."""

    left: Path  #: the left camera's video
    right: Path  #: the right camera's video
    fps: float
    t_hit: float  #: s from the videos' first frame to the ball's hitting-plane crossing
    hit_state: np.ndarray  #: (9,) the true hitting state
    goal: np.ndarray  #: (2,) the scenario's goal for this ball (m)

    def draw(self, index: int = 0) -> BallDraw:
        """The episode's ball for ``run_episode``: it is in the videos, the source only says
        the goal and when the ball is due (camera time 0 is the diagram's time 0)."""
        return BallDraw(index=index, goal=self.goal, hit_time=self.t_hit)


def render_serve_videos(
    folder: str | Path,
    rig: StereoRig,
    scenario: str = "serve",
    world: str = "realistic",
    seed: int = 5,
    lead_s: float = 0.2,
    tail_s: float = 0.6,
) -> ServeVideos:
    """Render ball 0 of ``scenario`` (``default_rng(seed)``) in ``world`` as the rig's cameras
    see it, at the rig's frame rate, into ``folder/<camera name>.avi`` (see the module doc)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    fps = float(rig.left.rate_hz)
    balls = make_scenario(scenario, physics=world).sample(np.random.default_rng(seed), 1)
    duration = float(balls.hit_time[0]) + tail_s
    _, states = trajectories(balls.start_state, duration, 1.0 / fps, PhysicsConfig.named(world))
    renderer = SceneRenderer(rig)
    paths = {cam.name: folder / f"{cam.name}.avi" for cam in rig.cameras}
    writers = {
        cam.name: cv2.VideoWriter(
            str(paths[cam.name]), cv2.VideoWriter_fourcc(*"FFV1"), fps, (cam.width, cam.height)
        )
        for cam in rig.cameras
    }
    lead = int(round(lead_s * fps))
    empty = None  # the scene without the ball, rendered once
    try:
        for k in range(int(round((lead_s + duration) * fps))):
            i = k - lead
            if 0 <= i < len(states):
                frames = renderer.render({"ball": states[i, 0, :3]})
            else:
                empty = empty or renderer.render({"ball": HIDDEN})
                frames = empty
            for name, rgb in frames.items():
                writers[name].write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    finally:
        for writer in writers.values():
            writer.release()
    left, right = (paths[cam.name] for cam in rig.cameras)
    return ServeVideos(
        left=left,
        right=right,
        fps=fps,
        t_hit=lead / fps + float(balls.hit_time[0]),
        hit_state=balls.hit_state[0].copy(),
        goal=balls.goal[0].copy(),
    )


__all__ = ["ServeVideos", "render_serve_videos"]
