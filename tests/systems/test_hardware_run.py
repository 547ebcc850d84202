"""The robot session's safety preamble (systems/hardware_run.py), against the RSI emulator in its
own process, in lock-step: an arm away from the ready pose is refused before any command, the
speed override reaches the planner, and Ctrl-C mid-run ramps the arm to rest within the limits
and ends RSI with Stop."""

from __future__ import annotations

import _thread
import json
import signal
import socket
import threading

import cv2
import numpy as np
import pytest
from test_swap_to_hardware import _render_serve  # noqa: E402  (its serve videos, not its tests)

from ttdrake.estimation.camera_model import default_stereo_rig
from ttdrake.hardware.camera_driver import CaptureSource, StereoCameraDriver
from ttdrake.hardware.plant import HardwarePlantConfig
from ttdrake.hardware.rsi_driver import RsiDriver, RsiDriverConfig
from ttdrake.hardware.rsi_emulator import EmulatorConfig, EmulatorProcess
from ttdrake.kinematics.robot import Q_READY
from ttdrake.learning.aprg import AprgAgent, AprgConfig
from ttdrake.learning.run_log import LOG_FILE
from ttdrake.scenarios.play import x_play_config
from ttdrake.systems.controller import ControllerConfig
from ttdrake.systems.hardware_run import (
    ReadyPoseError,
    SafetyConfig,
    check_ready_pose,
    run_hardware,
)
from ttdrake.systems.sim_arm import SIM_LATENCY

FPS = 150.0
CYCLE = 0.004


@pytest.fixture(scope="module")
def empty_videos(tmp_path_factory):
    """Two seconds of an empty scene per camera (no ball: the controller only holds the arm)."""
    tmp = tmp_path_factory.mktemp("videos")
    rig = default_stereo_rig(640, 512, FPS, dist=(0.0, 0.0, 0.0, 0.0, 0.0))
    for cam in rig.cameras:
        w = cv2.VideoWriter(
            str(tmp / f"{cam.name}.avi"), cv2.VideoWriter_fourcc(*"FFV1"), FPS, (640, 512)
        )
        for _ in range(int(2 * FPS)):
            w.write(np.full((512, 640, 3), 40, np.uint8))
        w.release()
    return tmp, rig


@pytest.fixture(scope="module")
def serve_videos(tmp_path_factory):
    """The swap test's rendered serve (the ball at its hit t_hit s into the videos)."""
    tmp = tmp_path_factory.mktemp("serve")
    rig = default_stereo_rig(640, 512, FPS, dist=(0.0, 0.0, 0.0, 0.0, 0.0))
    t_hit, _, goal = _render_serve(tmp, rig)
    return tmp, rig, t_hit, goal


def session(
    tmp_path, videos, q_start, interrupt_after_s=None, safety=None, goal=(2.0, 0.0), balls=None
):
    folder, rig = videos[:2]
    cameras = StereoCameraDriver(
        CaptureSource(folder / "camera_left.avi", fps=FPS, t_origin=0.0),
        CaptureSource(folder / "camera_right.avi", fps=FPS, t_origin=0.0),
    )
    driver = RsiDriver(RsiDriverConfig(host="127.0.0.1", port=0, lockstep=True)).start()
    emulator = EmulatorProcess(
        EmulatorConfig(
            driver_port=driver.address[1], lockstep=True, q_start=list(q_start), max_cycles=3000
        )
    )
    if interrupt_after_s is not None:  # Ctrl-C once the controller's clock passes this time

        def press_ctrl_c():
            driver.wait_for_time(interrupt_after_s, timeout_s=60.0)
            _thread.interrupt_main()

        threading.Thread(target=press_ctrl_c, daemon=True).start()
    agent = AprgAgent(AprgConfig(warmup_std=0.0, warmup_action=(0.0, 0.7, 0.0)))
    said = []
    # a host process that ignores SIGINT (as a test run may leave it): the session must still
    # turn Ctrl-C into its stop
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        run = run_hardware(
            tmp_path,
            2,
            driver,
            cameras,
            HardwarePlantConfig(CYCLE, 1.0 / FPS, 640, 512),
            rig,
            ControllerConfig(latency=SIM_LATENCY, goal=list(goal)),
            agent,
            safety=safety,
            realtime_rate=None,
            max_flight_s=1.0,
            balls=balls,
            say=said.append,
        )
        error = None
    except ReadyPoseError as exc:
        run, error = None, exc
    finally:
        signal.signal(signal.SIGINT, previous)
    report = emulator.join(20.0) or emulator.stop(10.0)
    return run, error, report, said, driver.stats()


def test_an_arm_away_from_the_ready_pose_is_refused_before_any_command(tmp_path, empty_videos):
    q = Q_READY.copy()
    q[0] += np.deg2rad(5.0)
    q[4] -= np.deg2rad(2.0)
    run, error, report, said, _ = session(tmp_path, empty_videos, q)
    assert run is None and error is not None
    msg = str(error)
    assert "A1 11.00 deg (ready 6.00)" in msg and "A5" in msg and "A2" not in msg, msg
    assert report.ended == "stop"  # Stop=1 went out: RSI ended without a move
    assert np.abs(np.asarray(report.q_setpoint) - q).max() < 1e-9  # nothing was commanded
    assert any("speed override 10 %" in line for line in said)


def test_ctrl_c_mid_stroke_ramps_the_arm_to_rest_within_the_limits_and_sends_stop(
    tmp_path, serve_videos
):
    folder, rig, t_hit, goal = serve_videos
    t_ctrl_c = t_hit - 0.1  # in the swing
    run, error, report, said, _ = session(
        tmp_path,
        serve_videos,
        Q_READY,
        interrupt_after_s=t_ctrl_c,
        safety=SafetyConfig(speed_override=1.0),
        goal=goal,
    )
    assert error is None and run.interrupted and run.time_scale == 1.0, said
    assert run.results == [] and any("Ctrl-C after 0 balls" in line for line in said)
    t = np.asarray(report.t) - report.t[0]
    v = np.diff(np.asarray(report.q_actual), axis=0) / CYCLE
    k = int(np.searchsorted(t, t_ctrl_c))
    assert np.abs(v[k - 5 : k]).max() > 0.5  # the arm was swinging (rad/s) when Ctrl-C came
    assert report.ended == "stop"  # Stop=1 ended RSI ...
    # ... once the driver's command was at rest: the controller's set point, which follows the
    # corrections through its own lag, is braking to rest then (under 0.05 rad/s, from over
    # 0.5 rad/s in the swing), and so are its axes, each cycle slower than the one before
    v_set = np.abs(np.diff(np.asarray(report.q_setpoint), axis=0) / CYCLE).max(axis=1)
    assert v_set[-1] < 0.05 and np.all(np.diff(v_set[-5:]) < 0)
    assert np.all(np.diff(np.abs(v).max(axis=1)[-5:]) < 0)
    assert report.speed_violations == report.accel_violations == 0  # within the limits
    assert report.window_violations == report.joint_limit_violations == 0


def test_the_speed_override_is_the_planners_time_scale(tmp_path, empty_videos):
    q = Q_READY + np.deg2rad([0.3, -0.2, 0.1, 0.0, 0.2, -0.3])  # within the 1 deg tolerance
    run, error, report, said, _ = session(
        tmp_path, empty_videos, q, interrupt_after_s=0.3, safety=SafetyConfig(speed_override=0.5)
    )
    assert error is None and run.interrupted and run.time_scale == 0.5
    assert any("speed override 50 %" in line for line in said)
    np.testing.assert_allclose(run.q_start, q, atol=1e-6)
    assert report.ended == "stop"


def test_each_balls_goal_is_the_scenarios(tmp_path, empty_videos):
    # X-play alternates its goals by ball on the robot as in the simulation (no ball comes:
    # each ball waits max_flight_s and is logged unseen, with its goal)
    run, error, report, said, _ = session(tmp_path, empty_videos, Q_READY, balls=x_play_config())
    assert error is None and not run.interrupted, said
    assert [r.goal for r in run.results] == [[2.2, -0.3], [2.2, 0.3]]
    logged = [json.loads(line)["goal"] for line in (tmp_path / LOG_FILE).read_text().splitlines()]
    assert logged == [[2.2, -0.3], [2.2, 0.3]]
    assert report.ended == "stop"


def test_the_ready_pose_check_names_each_joint_off():
    check_ready_pose(Q_READY + 0.001, Q_READY, np.deg2rad(1.0))
    with pytest.raises(ReadyPoseError, match="A6"):
        check_ready_pose(Q_READY + np.array([0, 0, 0, 0, 0, 0.1]), Q_READY, np.deg2rad(1.0))
    with pytest.raises(ReadyPoseError, match="no valid axis angles"):
        check_ready_pose(np.full(6, np.nan), Q_READY, np.deg2rad(1.0))
    with pytest.raises(ValueError, match="speed_override"):
        SafetyConfig(speed_override=1.5)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_the_scenario_sets_the_sessions_safety():
    from ttdrake.config.run_args import scenario_to_run_args
    from ttdrake.config.scenario import load_scenario

    s = load_scenario(
        None,
        [
            "plant.kind=hardware",
            "robot.speed_scale=0.2",
            "plant.hardware.ready_tolerance_deg=0.5",
            "plant.hardware.connect_timeout_s=3",
        ],
    )
    args = scenario_to_run_args(s)
    assert args["safety"] == SafetyConfig(0.2, float(np.deg2rad(0.5)), 3.0)
    assert args["controller_config"].planner.time_scale == 0.2  # one setting, one value
    assert args["rsi_config"].guard.speed_override == 0.2


def test_ttdrake_simulate_on_the_robot_refuses_what_is_not_safe_or_not_there(
    tmp_path, empty_videos, capsys
):
    from ttdrake.cli import main

    folder = empty_videos[0]
    base = ["simulate", "--plant", "hardware", "--out", str(tmp_path / "run")]
    assert main(base) == 2  # robot.speed_scale 1.0 without --full-speed
    assert "full speed" in capsys.readouterr().err
    slow = [*base, "--set", "robot.speed_scale=0.1"]
    missing = ["--set", f"plant.hardware.camera_left={tmp_path / 'none.avi'}"]
    assert main([*slow, *missing]) == 2
    assert "a camera did not open: no camera source" in capsys.readouterr().err
    videos = [
        "--set",
        f"plant.hardware.camera_left={folder / 'camera_left.avi'}",
        "--set",
        f"plant.hardware.camera_right={folder / 'camera_right.avi'}",
        "--set",
        "plant.hardware.rsi_host=127.0.0.1",
        "--set",
        f"plant.hardware.rsi_port={free_udp_port()}",
        "--set",
        "plant.hardware.connect_timeout_s=0.5",
    ]
    assert main([*slow, *videos]) == 2  # no controller sends
    captured = capsys.readouterr()
    assert "speed override 10 %" in captured.out and "RSI_ON" in captured.err


def test_a_folder_with_an_earlier_sessions_balls_is_refused_and_the_driver_closed(tmp_path):
    class Stub:
        address = ("127.0.0.1", 0)
        closed = False

        def close(self):
            self.closed = True

    (tmp_path / "episodes.jsonl").write_text('{"index": 0}\n')
    driver, cameras = Stub(), Stub()
    rig = default_stereo_rig(640, 512, FPS)
    with pytest.raises(FileExistsError, match="earlier session's balls"):
        run_hardware(tmp_path, 1, driver, cameras, None, rig, ControllerConfig(), None, say=len)
    assert driver.closed and cameras.closed
    assert (tmp_path / "episodes.jsonl").read_text() == '{"index": 0}\n'
