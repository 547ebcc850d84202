"""The RSI driver against the emulator on loopback: corrections, clamps, faults, clean stop.

Every test runs driver and emulator in lock-step (``_feed`` hands over one command per cycle and
waits for that cycle) or orders its datagrams itself (a hand-driven controller), so none depends
on thread scheduling; the lost-controller test waits only for lower bounds on a silence.
"""

from __future__ import annotations

import time

import numpy as np
from rsi_fixtures import FOREVER, HandController, lockstep_driver, rob

from ttdrake.hardware.kr6_limits import KR6_LIMITS
from ttdrake.hardware.rsi_driver import DriverState, RsiDriver, RsiDriverConfig
from ttdrake.hardware.rsi_emulator import RSI_START_Q, EmulatorConfig, RsiEmulator
from ttdrake.kinematics.kr6 import Q_READY

CYCLE = 0.004


def _pair(lockstep: bool = False, **emulator_kw) -> tuple[RsiDriver, RsiEmulator]:
    driver = RsiDriver(RsiDriverConfig(host="127.0.0.1", port=0, lockstep=lockstep)).start()
    emulator = RsiEmulator(
        EmulatorConfig(
            driver_port=driver.address[1], history_cycles=5000, lockstep=lockstep, **emulator_kw
        )
    ).start()
    if lockstep:
        return driver, emulator  # it connects with the first command
    t_end = time.monotonic() + 5.0
    while not driver.state().connected and time.monotonic() < t_end:
        time.sleep(0.01)
    assert driver.state().connected
    return driver, emulator


def _feed(driver: RsiDriver, q: np.ndarray, cycles: int) -> DriverState:
    """Lock-step: command ``q`` (rad) in cycles 0 .. cycles - 1 (stamped k * 4 ms), each time
    waiting for that cycle's datagram; returns the state of the last one."""
    for k in range(cycles):
        driver.set_command(q, k * CYCLE)
        state = driver.wait_for_time(k * CYCLE)
    return state


def test_driver_moves_the_axes_and_stops_cleanly() -> None:
    driver, emulator = _pair(lockstep=True)
    target = RSI_START_Q + np.deg2rad([5.0, -3.0, 4.0, 10.0, -6.0, 20.0])
    state = _feed(driver, target, 250)  # 1 s
    np.testing.assert_allclose(state.q_start, RSI_START_Q, atol=1e-6)
    np.testing.assert_allclose(state.q_measured, target, atol=np.deg2rad(2e-4))
    driver.close()
    report = emulator.stop()
    assert report.ended == "stop"  # the driver ramped down and sent Stop=1
    assert report.limit_violations == 0
    assert driver.state().stop_sent
    stats = driver.stats()
    assert stats.replies == 252 and stats.sessions == 1  # 250 cycles, the delayed one, Stop
    assert np.isfinite(stats.latency_ms_p99)


def test_rsi_starts_at_the_ready_pose_so_commanding_it_moves_nothing() -> None:
    """The KRL program moves to the ready pose before RSI_ON, and the planner commands it from
    t = 0: with the emulator's default start pose that is no correction at all. (When RSI
    started at the old home pose, 110 deg away on A2 and A3, the guard had to clamp the command
    to the +-90 deg window and the arm never reached the ready pose.)"""
    driver = RsiDriver(RsiDriverConfig(host="127.0.0.1", port=0, lockstep=True)).start()
    config = EmulatorConfig(driver_port=driver.address[1], history_cycles=5000, lockstep=True)
    emulator = RsiEmulator(config).start()  # its default start pose
    _feed(driver, Q_READY, 125)  # 0.5 s
    driver.close()
    report = emulator.stop()
    assert report.ended == "stop" and report.cycles == 127 and report.timely == 127
    assert report.window_violations == 0 and report.limit_violations == 0
    np.testing.assert_allclose(driver.state().q_start, Q_READY, rtol=0, atol=np.deg2rad(1e-4))
    # Every cycle the axes are at the ready pose, to the XML resolution: the start
    # pose and the correction are each rounded to 1e-4 deg on their way through the XML.
    xml = np.deg2rad(2e-4)
    np.testing.assert_allclose(report.q_actual, np.tile(Q_READY, (report.cycles, 1)), atol=xml)
    np.testing.assert_allclose(report.q_setpoint, report.q_actual, rtol=0, atol=xml)
    assert driver.stats().guard.position_clamped == 0


def test_out_of_limit_and_nan_commands_never_reach_the_controller() -> None:
    driver, emulator = _pair(lockstep=True)
    beyond = RSI_START_Q + np.array([4.0, -4.0, 4.0, 4.0, -4.0, 8.0])
    _feed(driver, beyond, 250)  # clamped to the joint limits and the +-90 deg window
    nan = RSI_START_Q.copy()
    nan[3] = np.nan
    assert not driver.set_command(nan, 250 * CYCLE)
    # No usable command: the watchdog stops the arm, which is at rest already: holding.
    assert driver.wait_for_time(251 * CYCLE).mode == "holding"
    driver.close()
    report = emulator.stop()
    assert report.ended == "stop"
    assert report.limit_violations == 0
    assert np.all(report.q_setpoint >= KR6_LIMITS.q_min - 1e-9)
    assert np.all(report.q_setpoint <= KR6_LIMITS.q_max + 1e-9)
    assert np.all(np.abs(report.q_setpoint - RSI_START_Q) <= np.deg2rad(90.0) + 1e-6)
    assert driver.stats().commands_rejected == 1
    assert driver.stats().guard.position_clamped > 0


def test_bad_datagrams_get_no_reply_and_are_counted() -> None:
    driver = lockstep_driver()
    ctl = HandController(driver.address)
    driver.set_command(RSI_START_Q, FOREVER)
    try:
        for data in (b"<Rob Type='KUKA'><AIPos", b"<Rob>" + b"x" * 2000 + b"</Rob>", b"\xff\xfe"):
            ctl.send(data)
        assert ctl.exchange(rob(1000)).ipoc == 1000  # the first reply is the good one's
        assert ctl.pending() == []
    finally:
        driver.close(0.2)
    assert driver.stats().rejected == {"malformed": 1, "oversized": 1, "encoding": 1}


def test_estop_ramps_to_rest_then_ends_rsi() -> None:
    driver, emulator = _pair(lockstep=True)
    _feed_motion(driver, lambda t: RSI_START_Q + np.array([0, 0, 0, 1.5 * t, 0, 0]), 150)
    driver.emergency_stop()  # from here on the driver answers at once: the ramp, then Stop
    assert emulator.wait(10.0)
    report = emulator.snapshot()
    assert report.ended == "stop" and report.limit_violations == 0
    assert report.accel_violations == 0
    v = np.diff(report.q_setpoint[:, 3]) / 0.004
    assert np.max(np.abs(v)) > 1.0  # it was moving
    # The ramp decelerates at a_max at most; the set points carry the XML's 1e-4 deg rounding
    # (the emulator's acceleration check above allows for it the same way).
    xml_dv = np.deg2rad(4e-4) / 0.004
    assert np.all(np.abs(np.diff(v[149:])) <= KR6_LIMITS.a_max[3] * 0.004 + xml_dv)
    # Its last step before Stop is the last of the ramp: below one cycle's deceleration.
    assert abs(v[-1]) <= KR6_LIMITS.a_max[3] * 0.004 * 1.001
    assert driver.state().mode in ("holding", "idle")
    driver.close()


def test_lost_controller_is_reported_and_a_restart_is_a_new_session() -> None:
    events: list[str] = []
    driver = RsiDriver(
        RsiDriverConfig(host="127.0.0.1", port=0, lockstep=True, lockstep_timeout_s=0.3),
        on_event=lambda kind, msg: events.append(kind),
    ).start()
    config = EmulatorConfig(driver_port=driver.address[1], lockstep=True, max_cycles=100)
    emulator = RsiEmulator(config).start()
    _feed(driver, RSI_START_Q, 100)
    assert emulator.wait(10.0) and emulator.snapshot().ended == "shutdown"
    t_end = time.monotonic() + 10.0  # an upper bound: the silence is 0.4 s (100 cycles)
    while "lost" not in events and time.monotonic() < t_end:
        time.sleep(0.01)
    assert "lost" in events and not driver.state().connected
    start2 = (RSI_START_Q + np.deg2rad([10, 0, 0, 0, 0, 0])).tolist()
    config2 = EmulatorConfig(
        driver_port=driver.address[1], lockstep=True, max_cycles=100, q_start=start2
    )
    emulator2 = RsiEmulator(config2).start()
    _feed(driver, np.array(start2), 100)
    assert emulator2.wait(10.0)
    np.testing.assert_allclose(driver.state().q_start, start2, atol=1e-6)
    assert driver.stats().sessions == 2 and driver.stats().lost_events == 1
    driver.close(0.2)


def _feed_motion(driver: RsiDriver, motion, cycles: int) -> DriverState:
    """Lock-step: command ``motion(t)`` in cycles 0 .. cycles - 1."""
    for k in range(cycles):
        driver.set_command(motion(k * CYCLE), k * CYCLE)
        state = driver.wait_for_time(k * CYCLE)
    return state
