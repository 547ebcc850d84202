"""Lock-step RSI: the driver, the emulator and the hardware plant give the same run whatever the
thread scheduling, and that run is what the pure models predict offline.

The plant runs are the hardware plant (``build_hardware_plant``) fed a TrajectorySource stroke
from the ready pose, against an :class:`EmulatorProcess` (its own process), with the Simulator not
paced at real time; each configuration runs once per module (the ``runs`` fixture), and the first
one runs twice for the bit-identity check.
"""

from __future__ import annotations

import socket
import threading

import numpy as np
import pytest
from test_hardware_plant import CYCLE, StrokeRun, run_stroke, stroke

from ttdrake.hardware.kr6_limits import KR6_LIMITS
from ttdrake.hardware.latency import LatencyConfig
from ttdrake.hardware.rsi_controller_model import controller_cycle, initial_axis_state
from ttdrake.hardware.rsi_driver import TIME_TOLERANCE_S, RsiDriver, RsiDriverConfig
from ttdrake.hardware.rsi_emulator import RSI_START_Q, EmulatorConfig
from ttdrake.hardware.rsi_guard import TRACKING, GuardConfig, MotionGuard
from ttdrake.hardware.rsi_messages import (
    RobMessage,
    SenMessage,
    build_rob,
    build_sen,
    parse_rob,
    parse_sen,
)

T_END = 1.5  #: s of stroke (the stroke is at rest again from 1.3 s)
WINDOW = EmulatorConfig().correction_window_rad
#: (command_delay_s, lag_cycles) of the plant runs: the defaults, and no delay with no lag.
CONFIGS = [(0.004, 1), (0.0, 0)]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[tuple, StrokeRun]:
    """The plant runs, keyed (command_delay_s, lag_cycles, repeat)."""
    done: dict[tuple, StrokeRun] = {}
    for key in [(*CONFIGS[0], 0), (*CONFIGS[1], 0), (*CONFIGS[0], 1)]:
        delay, lag, _ = key
        tmp = tmp_path_factory.mktemp("stroke")
        done[key] = run_stroke(tmp, stroke(), T_END, command_delay_s=delay, lag_cycles=lag)
    return done


def _through_xml_start() -> np.ndarray:
    """The start pose as the driver sees it: ASPos of the first <Rob>, 1e-4 deg in the XML."""
    rob = build_rob(RobMessage(ipoc=1000, q_actual=RSI_START_Q, q_setpoint=RSI_START_Q))
    return parse_rob(rob).q_setpoint


def _predict(run: StrokeRun, command_delay_s: float, lag_cycles: int) -> tuple:
    """AIPos and ASPos per cycle predicted offline from the commands the diagram sent: each
    reply k takes the command sampled at t_k - command_delay_s, shapes it with a MotionGuard,
    crosses the XML (1e-4 deg) and is applied by the controller model. The last recorded cycle
    is the one the driver answered with Stop (not applied)."""
    stamps = np.array([t for t, _ in run.commands])
    np.testing.assert_allclose(stamps, np.arange(len(stamps)) * CYCLE, rtol=0, atol=1e-12)
    guard = MotionGuard(GuardConfig(), _through_xml_start())
    axes = initial_axis_state(RSI_START_Q, lag_cycles)
    q_actual, q_setpoint = [], []
    n = run.report.cycles
    for k in range(n):
        q_actual.append(axes.q_actual)
        q_setpoint.append(axes.q_setpoint)
        if k == n - 1:
            break
        j = max(int(round((k * CYCLE - command_delay_s) / CYCLE)), 0)
        if k > 0:  # the first reply of a connection commands its origin (AK = 0)
            guard.step(run.commands[j][1])
        sen = build_sen(SenMessage(ipoc=1000 + 4 * k, correction=guard.correction))
        axes, clamps = controller_cycle(
            axes, parse_sen(sen).correction, RSI_START_Q, WINDOW, KR6_LIMITS, CYCLE
        )
        assert not clamps.any
    return np.array(q_actual), np.array(q_setpoint)


def test_two_lockstep_runs_are_bit_identical(runs) -> None:
    first, second = runs[(*CONFIGS[0], 0)].report, runs[(*CONFIGS[0], 1)].report
    assert first.cycles == second.cycles > T_END / CYCLE
    np.testing.assert_array_equal(first.q_actual, second.q_actual)
    np.testing.assert_array_equal(first.q_setpoint, second.q_setpoint)
    np.testing.assert_array_equal(first.t, second.t)
    assert first.ended == second.ended == "stop"


@pytest.mark.parametrize(("delay", "lag"), CONFIGS)
def test_emulator_history_is_the_offline_model_of_the_sent_commands(runs, delay, lag) -> None:
    """Through the driver's delay, the guard, the XML and the controller model the emulator's
    axes are predicted to 1e-9 rad (no XML tolerance needed: the prediction crosses the same
    XML)."""
    run = runs[(delay, lag, 0)]
    report = run.report
    assert report.ended == "stop" and report.late == 0 and report.limit_violations == 0
    # close() answers Stop to the first cycle the diagram did not feed: the one after the last
    # command, or the one after that with the one-cycle command delay.
    assert report.cycles == len(run.commands) + (2 if delay > 0 else 1)
    assert set(mode for _, mode in run.modes) <= {"resuming", TRACKING, "holding"}
    np.testing.assert_array_equal(run.q_start_driver, _through_xml_start())
    q_actual, q_setpoint = _predict(run, delay, lag)
    np.testing.assert_allclose(report.q_actual, q_actual, rtol=0, atol=1e-9)
    np.testing.assert_allclose(report.q_setpoint, q_setpoint, rtol=0, atol=1e-9)
    assert np.ptp(report.q_actual[:, 3]) > 0.7  # the stroke did move A4 by 0.8 rad


@pytest.mark.parametrize(("delay", "lag"), CONFIGS)
def test_axes_are_at_the_command_exactly_the_latency_later(runs, delay, lag) -> None:
    """The latency figure: the axes at t + command_latency_s are at the command sampled at t,
    with command_latency_s = driver delay + one RSI cycle + the servo lag (LatencyConfig): 12 ms,
    3 cycles, for a 4 ms delay and lag 1. One cycle more or less is far off while the arm moves."""
    latency = LatencyConfig(driver_command_delay_s=delay, controller_lag_s=lag * CYCLE)
    shift = int(round(latency.command_latency_s / CYCLE))
    assert shift == (3 if (delay, lag) == (0.004, 1) else 1)
    run = runs[(delay, lag, 0)]
    t_axes = run.report.t
    commands = np.array([q for _, q in run.commands])
    xml = np.deg2rad(2e-4)  # start pose and correction, each rounded to 1e-4 deg in the XML
    errors = {}
    for s in (shift - 1, shift, shift + 1):
        n = min(len(commands), len(t_axes) - s)
        np.testing.assert_allclose(t_axes[s : s + n] - t_axes[:n], s * CYCLE, atol=1e-12)
        errors[s] = np.max(np.abs(run.report.q_actual[s : s + n] - commands[:n]))
    assert errors[shift] <= xml, errors
    assert min(errors[shift - 1], errors[shift + 1]) > 100 * xml, errors


# ------------------------------------------------------------------ the driver on its own


class Controller:
    """A hand-driven RSI controller: sends one <Rob> per call, reads the reply if any."""

    def __init__(self, driver: RsiDriver) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.driver_address = driver.address

    def send(self, ipoc: int) -> None:
        """A <Rob> with the arm at rest at the ready pose."""
        rob = RobMessage(ipoc=ipoc, q_actual=RSI_START_Q, q_setpoint=RSI_START_Q)
        self.sock.sendto(build_rob(rob), self.driver_address)

    def reply(self, timeout_s: float) -> SenMessage | None:
        self.sock.settimeout(timeout_s)
        try:
            return parse_sen(self.sock.recvfrom(2048)[0])
        except TimeoutError:
            return None


def _lockstep_driver() -> RsiDriver:
    return RsiDriver(RsiDriverConfig(host="127.0.0.1", port=0, lockstep=True)).start()


def test_lockstep_driver_answers_a_cycle_only_once_its_command_exists() -> None:
    """Datagram k (virtual time k * 4 ms) waits for a command stamped >= t_k - 4 ms; the reply
    uses exactly that sample even when the stamps carry float noise below 1e-9 s."""
    driver = _lockstep_driver()
    ctl = Controller(driver)
    q0 = RSI_START_Q.copy()
    q1 = RSI_START_Q + np.array([0.0, 0.0, 0.0, 1e-3, 0.0, 2e-3])
    noise = 0.5 * TIME_TOLERANCE_S
    try:
        ctl.send(1000)
        # A negative check: a (wrong) reply would arrive within 0.2 s on any machine.
        assert ctl.reply(0.2) is None  # no command yet: the driver waits
        driver.set_command(q0, 0.0)
        assert ctl.reply(5.0).ipoc == 1000
        s0 = driver.wait_for_time(0.0)
        assert s0.t_measured == 0.0 and s0.session == 1
        ctl.send(1004)  # t = 4 ms needs the command at 0: already there
        assert ctl.reply(5.0).ipoc == 1004
        ctl.send(1008)  # t = 8 ms needs the command at 4 ms
        assert ctl.reply(0.2) is None
        driver.set_command(q1, CYCLE + noise)
        assert ctl.reply(5.0).ipoc == 1008
        s2 = driver.wait_for_time(2 * CYCLE - noise)
        assert s2.t_measured == 2 * CYCLE and s2.ipoc == 1008
        # The same guard fed the exact samples sends bit for bit the same (no interpolation
        # between the samples at 0 and 4 ms + noise: the evaluation time 4 ms is the second).
        guard = MotionGuard(GuardConfig(), s2.q_start)
        for q in (q0, q1):  # the first reply commanded the origin (AK = 0), no step
            guard.step(q)
        assert guard.mode == TRACKING
        np.testing.assert_array_equal(s2.q_sent, guard.q_out)
        # The state of an earlier cycle is still there, unchanged by the later ones.
        again = driver.wait_for_time(0.0, timeout_s=0.0)
        assert again.ipoc == 1000 and again.t_measured == 0.0
        np.testing.assert_array_equal(again.q_sent, s0.q_sent)
    finally:
        driver.close(1.0)


def test_lockstep_close_ends_a_wait_for_a_command_with_stop() -> None:
    driver = _lockstep_driver()
    ctl = Controller(driver)
    ctl.send(1000)  # no command will come: the driver waits (up to 10 s) ...
    assert ctl.reply(0.2) is None
    closer = threading.Thread(target=driver.close)
    closer.start()  # ... until close(): at rest already, so it answers Stop=1 at once
    sen = ctl.reply(5.0)
    closer.join(5.0)
    assert sen is not None and sen.ipoc == 1000 and sen.stop
    np.testing.assert_allclose(sen.correction, 0.0, atol=1e-9)
    assert driver.state().stop_sent and driver.stats().lockstep_timeouts == 0


def test_wait_for_time_times_out_without_a_controller() -> None:
    driver = _lockstep_driver()
    try:
        with pytest.raises(TimeoutError):
            driver.wait_for_time(0.0, timeout_s=0.05)
    finally:
        driver.close(1.0)
