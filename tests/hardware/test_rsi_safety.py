"""The RSI driver never jumps and trusts only its controller (issue 13, "Safety").

Lock-step runs against the emulator, a hand-driven controller whose datagrams the test orders,
or :meth:`RsiDriver.handle_datagram` fed made-up kernel receive stamps: nothing here depends on
how the machine schedules threads (the one sleep is a lower bound on a silence).
"""

from __future__ import annotations

import json
import re
import time

import numpy as np
import pytest
from rsi_fixtures import (
    CYCLE,
    FOREVER,
    HandController,
    feed,
    lockstep_driver,
    lockstep_pair,
    rob,
    smooth_motion,
)

from ttdrake.hardware.kr6_limits import KR6_LIMITS
from ttdrake.hardware.rsi_controller_model import controller_cycle, initial_axis_state
from ttdrake.hardware.rsi_driver import RsiDriver, RsiDriverConfig
from ttdrake.hardware.rsi_emulator import RSI_START_Q
from ttdrake.hardware.rsi_guard import GuardConfig
from ttdrake.hardware.rsi_messages import parse_sen

WINDOW = float(np.deg2rad(90.0))
XML = np.deg2rad(2e-4)  #: start pose and correction, each rounded to 1e-4 deg in the XML
STEP_MAX = KR6_LIMITS.v_max * CYCLE
ACCEL_STEP = KR6_LIMITS.a_max * CYCLE**2


# --------------------------------------------------------------------- missed replies, Delay


#: (fault at cycle 60, Delay rule, the driver's refusals): a reply lost after it was sent, or a
#: datagram that never came or was refused (no reply can come for it).
MISSED = [
    ("drop_sen", "consecutive", {}),
    ("drop_sen", "cumulative", {}),
    ("drop_rob", "consecutive", {}),
    ("drop_rob", "cumulative", {}),
    ("malformed", "consecutive", {"malformed": 1}),
    ("nan_field", "cumulative", {"bad_number": 1}),
    ("oversized", "consecutive", {"oversized": 1}),
]


@pytest.mark.parametrize(("fault", "rule", "refused"), MISSED)
def test_a_missed_reply_restarts_from_the_held_pose_at_rest(fault, rule, refused) -> None:
    """Cycle 60 goes without a reply mid-motion: the controller holds and reports it in Delay
    (which then stays at 1 for ever with the cumulative rule). The driver restarts once, at
    rest, from the set point the controller holds (the reply of cycle 59 when the datagram of
    cycle 60 never reached it, that of cycle 58 when its reply of 60 was lost: re-syncing on
    every Delay > 0 capped the cumulative case at a_max x cycle, and counting only the Delay
    rise put the restart one step back after a lost datagram): no speed or acceleration step,
    and exact tracking again soon after."""
    driver, emulator = lockstep_pair(faults={60: fault}, delay_rule=rule)
    feed(driver, smooth_motion, 400)  # 1.6 s; at rest from 1.2 s
    driver.close()
    report = emulator.stop()
    stats = driver.stats()
    assert report.ended == "stop" and report.late == 1 and report.max_consecutive_late == 1
    assert report.limit_violations == 0 and report.accel_violations == 0
    assert stats.missed_replies == 1 and stats.guard.resyncs == 1
    assert stats.rejected == refused
    steps = np.diff(report.q_setpoint, axis=0)
    assert np.max(np.abs(steps[59])) > 1e-3  # it was moving
    np.testing.assert_array_equal(steps[60], 0.0)  # the held cycle
    assert np.all(np.abs(steps[61]) <= ACCEL_STEP + XML)  # from rest
    # Tracking is exact again: the axes at cycle k are at the command of cycle k - 3.
    k = np.arange(150, report.cycles)
    expected = np.array([smooth_motion((i - 3) * CYCLE) for i in k])
    np.testing.assert_allclose(report.q_actual[k], expected, rtol=0, atol=XML)


def test_a_datagram_claiming_delay_and_a_far_aspos_moves_nothing() -> None:
    """A <Rob> with Delay=1 and ASPos A1 60 deg away (forged, or a configuration whose ASPos
    leaves out the correction): the driver restarts from its own record of what the controller
    holds, never from ASPos (the old re-sync stepped 60 deg in one cycle)."""
    driver = lockstep_driver()
    ctl = HandController(driver.address)
    driver.set_command(RSI_START_Q + np.array([0, 0, 0, 0, 0, 0.05]), FOREVER)
    try:
        sent = [ctl.exchange(rob(1000 + 4 * k)).correction for k in range(60)]
        far = RSI_START_Q + np.deg2rad([60.0, 0, 0, 0, 0, 0])
        sent.append(ctl.exchange(rob(1240, q_setpoint=far, delay=1)).correction)
        sent += [ctl.exchange(rob(1244 + 4 * k, delay=1)).correction for k in range(20)]
    finally:
        driver.close(0.2)
    steps = np.abs(np.diff(np.array(sent), axis=0))
    assert np.all(steps <= STEP_MAX + XML)
    np.testing.assert_allclose(np.array(sent)[:, 0], 0.0, atol=XML)  # A1 never moved
    np.testing.assert_allclose(sent[-1][5], 0.05, atol=XML)  # A6 back at the command
    assert driver.stats().guard.resyncs == 1
    np.testing.assert_allclose(driver.state().q_start, RSI_START_Q, atol=XML)


# --------------------------------------------------------------------- who may talk to us


def test_datagrams_from_any_other_source_are_ignored_once_locked() -> None:
    """Two forged <Rob> from another port mid-run: one 105 cycles ahead (answering it made every
    real IPOC stale and RSI ended), one with Delay=1 and a far ASPos. Neither is answered; the
    run goes on with every cycle timely."""
    driver, emulator = lockstep_pair()
    forger = HandController(driver.address)
    try:
        state = feed(driver, smooth_motion, 50)
        forger.send(rob(state.ipoc + 420))
        forger.send(rob(state.ipoc + 8, q_setpoint=RSI_START_Q + 1.0, delay=1))
        feed(driver, smooth_motion, 300, start=50)
    finally:
        driver.close()
        report = emulator.stop()
    assert report.ended == "stop" and report.late == 0
    assert report.limit_violations == 0 and report.accel_violations == 0
    assert driver.stats().rejected == {"foreign_source": 2}
    assert forger.pending() == []  # handled before the datagrams that came after them


def test_an_ipoc_the_clock_cannot_explain_is_refused() -> None:
    """From the locked source itself (a spoofed address): an IPOC 107 cycles ahead is refused
    (``ipoc_jump``), one far behind with another ASPos is not a new session (``stale_ipoc``)."""
    driver = lockstep_driver()
    ctl = HandController(driver.address)
    driver.set_command(RSI_START_Q, FOREVER)
    ipoc = 5_000_000
    try:
        ctl.exchange(rob(ipoc))
        ctl.exchange(rob(ipoc + 4))  # the increment, 4, is learned here
        ctl.send(rob(ipoc + 8 + 420))
        ctl.send(rob(ipoc - 2_000_000, q_setpoint=RSI_START_Q + 0.5))
        sen = ctl.exchange(rob(ipoc + 8))
        assert sen.ipoc == ipoc + 8  # the first reply after the forged ones is the real one's
        assert ctl.pending() == []
        state = driver.state()
    finally:
        driver.close(0.2)
    assert state.session == 1
    np.testing.assert_allclose(state.q_start, RSI_START_Q, atol=XML)
    assert driver.stats().rejected == {"ipoc_jump": 1, "stale_ipoc": 1}


def test_a_new_connection_starts_only_after_the_old_one_is_lost() -> None:
    """A second controller is ignored while the first is alive; once the first has been silent
    for the lost-controller time it locks on, and its first reply commands its measured pose
    (AK = 0 around its own ASPos). Then the first one is the stranger."""
    driver = lockstep_driver(lockstep_timeout_s=0.3, lost_after_cycles=25)
    ctl1, ctl2 = HandController(driver.address), HandController(driver.address)
    pose2 = RSI_START_Q + np.deg2rad([10.0, -5.0, 5.0, 0.0, 0.0, 20.0])
    driver.set_command(RSI_START_Q + np.array([0, 0, 0, 0, 0, 0.02]), FOREVER)
    try:
        for k in range(10):
            ctl1.exchange(rob(1000 + 4 * k))
        ctl2.send(rob(7000, q_actual=pose2))
        ctl1.exchange(rob(1040))
        assert ctl2.pending() == []
        time.sleep(0.5)  # a lower bound: the driver's silence is longer than its 0.3 s
        first = ctl2.exchange(rob(7004, q_actual=pose2))
        state = driver.state()
        ctl1.send(rob(1044))
        ctl2.exchange(rob(7008, q_actual=pose2))
        assert ctl1.pending() == []
    finally:
        driver.close(0.2)
    np.testing.assert_array_equal(first.correction, 0.0)
    assert state.session == 2
    np.testing.assert_allclose(state.q_start, pose2, atol=XML)
    stats = driver.stats()
    assert stats.lost_events == 1 and stats.rejected == {"foreign_source": 2}


@pytest.mark.parametrize("cycle_s", [0.004, 0.012])
def test_the_lost_controller_rule_is_the_timeout_scaled_to_the_cycle(cycle_s: float) -> None:
    """Real-time rule on the kernel stamps: 100 cycles of silence (0.4 s at 4 ms, 1.2 s in the
    12 ms IPO mode) before another source may lock on."""
    driver = RsiDriver(RsiDriverConfig(host="127.0.0.1", guard=GuardConfig(cycle_s=cycle_s)))
    a, b = ("127.0.0.1", 40001), ("127.0.0.1", 40002)
    step = int(round(cycle_s * 1000))
    t0 = 100.0
    for k in range(20):
        driver.set_command(RSI_START_Q, t0 + k * cycle_s)
        assert driver.handle_datagram(rob(1000 + step * k), a, t0 + k * cycle_s) is not None
    assert abs(driver.stats().cycle_measured_ms - cycle_s * 1000) < 1e-6
    t_last = t0 + 19 * cycle_s
    driver.set_command(RSI_START_Q, t_last + 101 * cycle_s)
    assert driver.handle_datagram(rob(90000), b, t_last + 99 * cycle_s) is None
    sen = driver.handle_datagram(rob(90000 + step), b, t_last + 101 * cycle_s)
    assert sen is not None and parse_sen(sen).ipoc == 90000 + step
    stats = driver.stats()
    assert stats.sessions == 2 and stats.lost_events == 1
    assert stats.rejected == {"foreign_source": 1}


# ------------------------------------------------------------------- the measured cycle


def _run_on_stamps(stamps: np.ndarray, period: float, command, ipoc_step: int = 1):
    """Feed datagrams received at ``stamps`` (s) from a controller whose model cycles every
    ``period`` (s) through handle_datagram; commands are stamped on the controller's cycle
    times. Returns the corrections sent and the speed / acceleration flags of the model."""
    driver = RsiDriver(RsiDriverConfig(host="127.0.0.1"))
    axes = initial_axis_state(RSI_START_Q, 1)
    addr = ("127.0.0.1", 40000)
    t_cycle = stamps[0] + period * np.arange(len(stamps))
    sent, speed, accel = [], 0, 0
    for k, t_rx in enumerate(stamps):
        driver.set_command(command(t_cycle[k] - t_cycle[0]), t_cycle[k])
        data = rob(1000 + ipoc_step * k, q_actual=axes.q_actual, q_setpoint=axes.q_setpoint)
        sen = parse_sen(driver.handle_datagram(data, addr, float(t_rx)))
        sent.append(sen.correction)
        axes, flags = controller_cycle(
            axes, sen.correction, RSI_START_Q, WINDOW, KR6_LIMITS, period
        )
        speed += flags.speed
        accel += flags.accel
    return driver, np.array(sent), speed, accel


def test_steps_are_limited_by_the_measured_cycle_of_a_faster_controller() -> None:
    """A controller cycling every 2.5 ms against a driver configured for 4 ms: the steps fit
    2.5 ms (they were 1.6 x the speed limit), and the arm still runs at the speed limit."""
    period = 0.0025
    stamps = 100.0 + period * np.arange(400)
    target = RSI_START_Q + np.array([0.0, 0.0, 0.0, 1.0, 0.0, 1.5])
    driver, sent, speed, accel = _run_on_stamps(stamps, period, lambda t: target)
    assert speed == 0 and accel == 0
    assert abs(driver.stats().cycle_measured_ms - 2.5) < 1e-6
    a6 = np.abs(np.diff(sent[:, 5]))
    assert np.max(a6) > 0.999 * KR6_LIMITS.v_max[5] * period  # full speed for 2.5 ms cycles
    np.testing.assert_allclose(sent[-1], target - RSI_START_Q, atol=XML)


def test_late_datagrams_neither_lengthen_the_cycle_nor_jitter_the_commands() -> None:
    """A 4 ms controller whose datagrams arrive late by a few 10 us, and one in five by up to
    1.5 ms (seeded): the driver samples the command on the controller's cycle clock, not on the
    jittered stamps (which put up to 2e-3 rad of noise into the commands, acceleration steps the
    guard then had to smooth), so the trajectory is reproduced within 1e-5 rad, without speed
    or acceleration steps."""
    rng = np.random.default_rng(4)
    n = 400
    late = rng.exponential(20e-6, n) + (rng.random(n) < 0.2) * rng.uniform(0.0, 0.0015, n)
    stamps = 100.0 + CYCLE * np.arange(n) + late
    driver, sent, speed, accel = _run_on_stamps(stamps, CYCLE, smooth_motion, ipoc_step=4)
    assert speed == 0 and accel == 0
    assert driver.stats().guard.jumps_smoothed == 0
    # Reply k carries the command of cycle k - 1 (the one-cycle delay).
    expected = np.array([smooth_motion((k - 1) * CYCLE) for k in range(1, n)]) - RSI_START_Q
    error = np.abs(sent[1:] - expected)
    assert np.max(error[50:]) < 1e-5, np.max(error[50:])
    assert abs(driver.stats().cycle_measured_ms - 4.0) < 0.2


# ------------------------------------------------------------------ counting, fault dumps


def test_every_refused_datagram_is_counted_and_the_last_datagrams_are_written_out(tmp_path):
    driver = lockstep_driver(fault_log_dir=str(tmp_path))
    ctl, other = HandController(driver.address), HandController(driver.address)
    driver.set_command(RSI_START_Q, FOREVER)
    nan = re.sub(rb'A1="[^"]*"', b'A1="nan"', rob(1004), count=1)
    try:
        ctl.exchange(rob(1000))
        for data in (b"<Rob Type='KUKA'><AIPos", nan, b"\xff\xfe"):
            ctl.send(data)
        other.send(rob(1008))
        ctl.send(rob(996))
        ctl.exchange(rob(1004))
        assert ctl.pending() == [] and other.pending() == []
    finally:
        driver.close(0.2)
    causes = ("malformed", "non_finite", "encoding", "foreign_source", "stale_ipoc")
    assert driver.stats().rejected == dict.fromkeys(causes, 1)
    assert [d.cause for d in driver.fault_dumps()] == list(causes)
    files = sorted(tmp_path.glob("rsi-fault-*.jsonl"))
    assert [f.stem.split("-", 3)[3] for f in files] == list(causes)
    lines = [json.loads(line) for line in files[1].read_text().splitlines()]
    # The good datagram, its reply, the malformed one, then the NaN one that made the dump.
    assert [line["verdict"] for line in lines] == ["new", "reply", "malformed", "non_finite"]
    assert lines[-1]["datagram"] == nan.decode()
    assert lines[0]["source"] == list(ctl.sock.getsockname())
