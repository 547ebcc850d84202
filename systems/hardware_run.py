"""A run on the robot: the closed loop on the hardware plant, after a safety preamble.

:func:`run_hardware` is what ``ttdrake simulate --plant hardware`` runs: the controller diagram of
the simulation (``build_hardware_loop``: the same perception, APRG, planner, decision rule)
against the KR6 over RSI and the two cameras, learning online from the tracker's view of each
return (there is no ground truth on the robot). Before the first command it goes through a
preamble that a person starting a session on a real cell expects:

1. Speed override. The planner's ``time_scale`` is set to ``SafetyConfig.speed_override`` for the
   session (0.1 for first runs: every stroke, its follow-through and its return take ten times as
   long, and so arrive far too late to meet a ball; 1.0 plays). It is printed, with the other
   settings, before anything moves.
2. The arm at the ready pose. RSI corrections are checked against a window around the pose RSI
   started from, and the planner plans every stroke from the ready pose (the KRL program moves
   there with a PTP before RSI_ON). The driver waits for the controller's first datagram (at
   most ``connect_timeout_s``) and compares its measured axes (AIPos) with the ready pose: any
   joint further than ``ready_tolerance_rad`` away ends the session at once (the driver sends
   Stop=1 without having commanded anything) with a :class:`ReadyPoseError` naming the joints.
3. Ctrl-C. SIGINT during the run (in a ball or between balls) stops the episode loop; the driver
   then ramps the arm to rest within its acceleration limits and sends Stop=1
   (``RsiDriver.close``), and the run returns what it played (``HardwareRun.interrupted``). This
   is a software stop: the cell's e-stop circuit must stay wired.

Each ball's :class:`~ttdrake.systems.episodes.EpisodeResult` is appended to the episode log as
it is played (flushed and fsynced, ``RunLog``) and the agent saved after it, so a crash loses no
ball's learning. A session is not resumable the way a simulation is: the world does not rewind.
"""

from __future__ import annotations

import dataclasses
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ttdrake.estimation.camera_model import StereoRig
from ttdrake.learning.aprg import AprgAgent
from ttdrake.learning.run_log import LOG_FILE, RunLog
from ttdrake.systems.closed_loop import BallDraw, build_hardware_loop
from ttdrake.systems.controller import ControllerConfig
from ttdrake.systems.episodes import EpisodeResult, run_episode

AGENT_FILE = "agent.pt"


@dataclass
class SafetyConfig:
    """The preamble's settings (see the module docstring)."""

    speed_override: float = 0.1  #: the planner's time_scale for the session, (0, 1]
    ready_tolerance_rad: float = float(np.deg2rad(1.0))  #: per joint, measured vs ready pose
    connect_timeout_s: float = 10.0  #: longest wait for the controller's first datagram (s)

    def __post_init__(self) -> None:
        if not 0.0 < self.speed_override <= 1.0:
            raise ValueError(f"speed_override must be in (0, 1], got {self.speed_override}")
        if not self.ready_tolerance_rad > 0.0:
            raise ValueError(f"ready_tolerance_rad must be > 0, got {self.ready_tolerance_rad}")
        if not self.connect_timeout_s > 0.0:
            raise ValueError(f"connect_timeout_s must be > 0 s, got {self.connect_timeout_s}")


class ReadyPoseError(RuntimeError):
    """The arm is not at the ready pose when the session starts."""


class NoController(RuntimeError):
    """No RSI datagram came from the controller in time."""


@dataclass
class HardwareRun:
    """What :func:`run_hardware` played."""

    results: list[EpisodeResult]
    interrupted: bool  #: ended by Ctrl-C (SIGINT) before its last ball
    q_start: np.ndarray  #: the measured axes when the session started (rad)
    time_scale: float  #: the planner's, as the loop ran (the speed override)
    preamble: list[str] = field(default_factory=list)  #: the lines printed before the first ball


def check_ready_pose(q_measured: np.ndarray, q_ready: np.ndarray, tolerance_rad: float) -> None:
    """ReadyPoseError naming every joint further than ``tolerance_rad`` from the ready pose."""
    q_measured, q_ready = np.asarray(q_measured, float), np.asarray(q_ready, float)
    if q_measured.shape != q_ready.shape or not np.all(np.isfinite(q_measured)):
        raise ReadyPoseError(f"the controller reports no valid axis angles: {q_measured}")
    off = np.abs(q_measured - q_ready)
    bad = np.flatnonzero(off > tolerance_rad)
    if len(bad):
        joints = ", ".join(
            f"A{j + 1} {np.rad2deg(q_measured[j]):.2f} deg (ready {np.rad2deg(q_ready[j]):.2f})"
            for j in bad
        )
        raise ReadyPoseError(
            f"the arm is not at the ready pose (tolerance {np.rad2deg(tolerance_rad):.2f} deg): "
            f"{joints}. Move it there (the KRL program's PTP before RSI_ON) and start again."
        )


def preamble_lines(safety: SafetyConfig, config: ControllerConfig, address) -> list[str]:
    """What the session is about to do, for the person at the pendant."""
    q = ", ".join(f"{np.rad2deg(v):.1f}" for v in config.planner.q_ready)
    return [
        f"RSI driver listening on {address[0]}:{address[1]}",
        f"speed override {100 * safety.speed_override:.0f} % (the planner's time scale)"
        + ("" if safety.speed_override == 1.0 else ": strokes too slow to meet a ball"),
        f"the arm must be at the ready pose [{q}] deg, within "
        f"{np.rad2deg(safety.ready_tolerance_rad):.1f} deg per joint",
        "Ctrl-C ramps the arm to rest and sends Stop; keep a hand on the cell's e-stop",
    ]


def _wait_for_controller(driver, timeout_s: float) -> np.ndarray:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        q = driver.received_pose()  # the first datagram's AIPos, before any reply is sent
        if np.all(np.isfinite(q)):
            return q
        time.sleep(0.002)
    raise NoController(
        f"no RSI datagram from the controller within {timeout_s:.0f} s: is the KRL program at "
        "RSI_ON, and does its Ethernet configuration send to this address and port?"
    )


def run_hardware(
    out_dir: str | Path,
    episodes: int,
    driver,
    cameras,
    plant_config,
    rig: StereoRig,
    controller_config: ControllerConfig,
    agent: AprgAgent,
    safety: SafetyConfig | None = None,
    realtime_rate: float | None = 1.0,
    max_flight_s: float = 3.0,
    balls: Any = None,
    say: Callable[[str], None] = print,
    progress: Callable[[EpisodeResult, list[EpisodeResult]], None] | None = None,
) -> HardwareRun:
    """Play ``episodes`` balls on the robot, learning from the tracker (see the module
    docstring). ``driver``: a started ``RsiDriver`` (this function closes it: ramp to rest,
    Stop=1); ``cameras``: a ``StereoCameraDriver``; ``plant_config``: ``HardwarePlantConfig``.
    ``realtime_rate`` 1.0 on the robot (None with a lock-step emulator). Each ball waits
    ``max_flight_s`` for its ball (a ball machine or a person serves). Ball i's goal is
    ``balls.goal_at`` of it (``balls``: the scenario's distribution config, as in the
    simulation; None: ``controller_config.goal`` for every ball). Raises NoController or
    ReadyPoseError before anything is commanded, and FileExistsError where ``out_dir`` already
    holds a session's episode log."""
    from ttdrake.hardware.plant import build_hardware_plant

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    safety = safety or SafetyConfig()
    config = dataclasses.replace(
        controller_config,
        planner=dataclasses.replace(controller_config.planner, time_scale=safety.speed_override),
    )
    lines = preamble_lines(safety, config, driver.address)
    for line in lines:
        say(line)
    out = Path(out_dir)
    interrupted = False
    results: list[EpisodeResult] = []
    q_start = np.full(len(config.planner.q_ready), np.nan)
    # Ctrl-C must reach this loop as KeyboardInterrupt whatever the process had installed
    # (a host that ignores SIGINT, or set it to the default action, would kill or keep the arm)
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        log_path = out / LOG_FILE
        if log_path.exists() and log_path.stat().st_size > 0:
            # a session's balls cost time on the robot: never overwrite them
            raise FileExistsError(
                f"{log_path} holds an earlier session's balls: use another folder"
            )
        q_start = _wait_for_controller(driver, safety.connect_timeout_s)
        check_ready_pose(q_start, np.asarray(config.planner.q_ready), safety.ready_tolerance_rad)
        say("at the ready pose: starting")
        plant = build_hardware_plant(
            driver, cameras, plant_config, q_initial=q_start, export_capture_time=True
        )
        loop = build_hardware_loop(agent, plant, rig, config, realtime_rate=realtime_rate)
        if loop.controller.planner.planner.config.time_scale != safety.speed_override:
            raise RuntimeError("the speed override did not reach the planner")  # never: a guard
        with RunLog(out) as log:
            log.start(resume=False, identity={"command": "hardware"})
            for i in range(episodes):
                # the ball comes from the cell; its goal from the scenario
                goal = config.goal if balls is None else balls.goal_at(np.array([i]))[0]
                draw = BallDraw(index=i, goal=np.asarray(goal, dtype=float))
                result = run_episode(
                    loop, agent, draw, reward_source="tracker", max_flight_s=max_flight_s
                )
                log.append(result.to_json())
                results.append(result)
                agent.save(out / AGENT_FILE)  # atomic
                if progress is not None:
                    progress(result, results)
    except KeyboardInterrupt:
        interrupted = True
        say(f"Ctrl-C after {len(results)} balls: ramping the arm to rest, then Stop")
    finally:
        driver.close()  # ramp to rest within the limits, Stop=1, socket closed
        cameras.close()
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    return HardwareRun(results, interrupted, q_start, config.planner.time_scale, lines)


__all__ = [
    "HardwareRun",
    "NoController",
    "ReadyPoseError",
    "SafetyConfig",
    "check_ready_pose",
    "preamble_lines",
    "run_hardware",
]
