"""The controller emulator's rules: consecutive-late timeout, Delay, clamps, acceleration steps,
Stop, lock-step, the controller variants; and the pure controller model it runs each cycle
(:mod:`ttdrake.hardware.rsi_controller_model`). Every run is lock-step: which cycles are late is
set by the fault schedule (``drop_sen`` and the other withheld faults), not by scheduling."""

from __future__ import annotations

import socket
import threading

import numpy as np
import pytest

from ttdrake.hardware.kr6_limits import KR6_LIMITS
from ttdrake.hardware.rsi_controller_model import (
    ACCEL_TOLERANCE_RAD,
    CLAMP_TOLERANCE_RAD,
    AxisState,
    controller_cycle,
    initial_axis_state,
)
from ttdrake.hardware.rsi_emulator import RSI_START_Q, EmulatorConfig, RsiEmulator
from ttdrake.hardware.rsi_messages import (
    RsiMessageError,
    SenMessage,
    build_sen,
    parse_rob,
    parse_sen,
)

CYCLE = 0.004
WINDOW = float(np.deg2rad(90.0))
STEP_MAX = KR6_LIMITS.v_max * CYCLE  #: largest set-point step per cycle (rad)
TOL = CLAMP_TOLERANCE_RAD


class Responder(threading.Thread):
    """A scripted PC side: answers <Rob> datagrams with ``policy(count, rob)``'s correction,
    or not at all when the policy returns None; a datagram it cannot parse is not answered."""

    def __init__(self, policy) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.policy = policy
        self.delays: list[int] = []
        self.datagrams: list[bytes] = []  #: every datagram received, as received
        self.sent: list[np.ndarray] = []  #: corrections sent, as the controller parses them
        self.done = threading.Event()

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def run(self) -> None:
        count = 0
        while not self.done.is_set():
            try:
                data, addr = self.sock.recvfrom(2048)
            except TimeoutError:
                continue
            self.datagrams.append(data)
            try:
                rob = parse_rob(data)
            except RsiMessageError:
                continue
            self.delays.append(rob.delay)
            reply = self.policy(count, rob)
            count += 1
            if reply is not None:
                corr, stop = reply
                datagram = build_sen(SenMessage(rob.ipoc, corr, stop))
                self.sent.append(parse_sen(datagram).correction)
                self.sock.sendto(datagram, addr)


def _run(policy, cycles: int, **kw) -> tuple:
    responder = Responder(policy)
    responder.start()
    emulator = RsiEmulator(
        EmulatorConfig(driver_port=responder.port, max_cycles=cycles, history_cycles=cycles, **kw)
    )
    report = emulator.run(duration_s=10.0)
    responder.done.set()
    responder.join(1.0)
    return report, responder


def _answer_zero(i: int, rob) -> tuple:
    return (np.zeros(6), None)


def test_isolated_late_replies_are_survived() -> None:
    drops = {k: "drop_sen" for k in range(5, 300, 10)}
    report, responder = _run(_answer_zero, 300, lockstep=True, faults=drops)
    assert report.ended == "shutdown" and report.cycles == 300
    assert report.late == 30 and report.timely == 270 and report.max_consecutive_late == 1
    # Delay counts consecutive late cycles and falls back once replies are timely again.
    expected = [1 if k - 1 in drops else 0 for k in range(300)]
    assert responder.delays == expected


def test_a_run_of_late_replies_ends_rsi_at_the_timeout() -> None:
    drops = {k: "drop_sen" for k in range(50, 1000)}
    report, responder = _run(_answer_zero, 1000, lockstep=True, faults=drops)
    assert report.ended == "timeout" and report.cycles == 150  # the hundredth late cycle
    assert report.max_consecutive_late == 100 and report.late == 100
    assert max(responder.delays) == 99  # the last datagram before the end reported 99


def test_timeout_is_configurable() -> None:
    drops = dict.fromkeys(range(1000), "drop_sen")
    report, _ = _run(_answer_zero, 1000, lockstep=True, timeout_cycles=10, faults=drops)
    assert report.ended == "timeout" and report.cycles == 10


@pytest.mark.parametrize(
    ("rule", "expected"),
    [
        ("consecutive", [0] * 6 + [1, 2] + [0] * 13 + [1] + [0] * 8),
        ("cumulative", [0] * 6 + [1] + [2] * 14 + [3] * 9),
    ],
)
def test_delay_follows_the_controllers_rule(rule: str, expected: list[int]) -> None:
    """Replies 5, 6 and 20 lost: consecutive late cycles (falling back on a timely reply) or
    all late cycles so far (never falling back), as controllers differ."""
    drops = dict.fromkeys((5, 6, 20), "drop_sen")
    report, responder = _run(_answer_zero, 30, lockstep=True, faults=drops, delay_rule=rule)
    assert report.ended == "shutdown" and report.late == 3
    assert responder.delays == expected


def test_the_variants_write_their_own_dialect() -> None:
    """TYPE spelling, no ASPos, IPOC counting cycles, a 12 ms cycle counting ms."""
    _, responder = _run(
        _answer_zero, 3, lockstep=True, type_attribute="TYPE", send_aspos=False, ipoc_increment=1
    )
    assert all(
        d.startswith(b'<Rob TYPE="KUKA">') and b"<ASPos" not in d for d in responder.datagrams
    )
    assert [parse_rob(d).ipoc for d in responder.datagrams] == [1000, 1001, 1002]
    _, responder = _run(_answer_zero, 3, lockstep=True, cycle_s=0.012)
    assert [parse_rob(d).ipoc for d in responder.datagrams] == [1000, 1012, 1024]
    assert parse_rob(responder.datagrams[0]).q_setpoint is not None


def test_a_resending_controller_asks_again_with_the_same_ipoc() -> None:
    report, responder = _run(
        _answer_zero, 20, lockstep=True, resend_ipoc=True, faults={10: "drop_sen"}
    )
    ipocs = [parse_rob(d).ipoc for d in responder.datagrams]
    assert ipocs == [1000 + 4 * k for k in range(11)] + [1040] + [
        1000 + 4 * k for k in range(11, 20)
    ]
    assert responder.datagrams[10] == responder.datagrams[11]  # the same bytes again
    assert report.resent == 1 and report.late == 0 and report.timely == 20


def test_withheld_datagrams_are_late_at_once_in_lockstep() -> None:
    """Dropped, truncated, NaN-bearing and oversized datagrams: no reply can come, so in
    lock-step each is a late cycle at once (a wrong reply would show up as a stale one)."""
    faults = {5: "drop_rob", 10: "malformed", 15: "nan_field", 20: "oversized"}
    report, responder = _run(_answer_zero, 30, lockstep=True, faults=faults)
    assert report.ended == "shutdown" and report.cycles == 30
    assert report.late == 4 and report.stale_replies == 0
    assert not report.timely_mask[list(faults)].any()
    assert len(responder.datagrams) == 29  # all but the dropped one arrived
    assert report.faults_injected == {kind: 1 for kind in faults.values()}


def test_corrections_are_absolute_and_clamped_to_the_window() -> None:
    big = np.deg2rad([120.0, 0, 0, 0, 0, 0])

    def policy(i: int, rob):
        return (big * min(i, 100) / 100.0, None)  # ramps A1 towards 120 deg

    # Lock-step: every cycle is answered, so the run is the same whatever the scheduling.
    report, _ = _run(policy, 200, stop_on_violation=False, lockstep=True)
    assert report.window_violations == 124  # replies 76 to 199 ask for more than 90 deg
    a1 = report.q_setpoint[:, 0]
    assert np.max(a1) <= RSI_START_Q[0] + WINDOW + 1e-6
    np.testing.assert_allclose(a1[-1], RSI_START_Q[0] + WINDOW, atol=1e-6)
    # The actual axes follow the set point one cycle late.
    np.testing.assert_allclose(report.q_actual[1:], report.q_setpoint[:-1])


def test_a_speed_violation_ends_rsi_with_the_monitor_on() -> None:
    jump = np.deg2rad([10.0, 0, 0, 0, 0, 0])  # 10 deg in one 4 ms cycle: 2500 deg/s
    report, _ = _run(lambda i, rob: (jump if i >= 5 else np.zeros(6), None), 100, lockstep=True)
    assert report.ended == "limit" and report.speed_violations == 1 and report.cycles == 6


def test_stop_ends_rsi() -> None:
    report, _ = _run(lambda i, rob: (np.zeros(6), i >= 20), 100, lockstep=True)
    assert report.ended == "stop" and report.cycles == 21


# ------------------------------------------------------------------------------ lock-step


def test_lockstep_keeps_every_cycle_on_time_on_the_controller_clock() -> None:
    """Lock-step: cycle times are k * cycle_s, Delay stays 0, the recorded set points are the
    controller model run on the replies the PC sent (the emulator has no copy of the rule)."""

    def policy(i: int, rob):  # A4 and A6 sweep at 1 and 2 rad/s: within every limit
        return (np.array([0, 0, 0, 1.0, 0, 2.0]) * i * CYCLE, None)

    report, responder = _run(policy, 150, lockstep=True, lag_cycles=2)
    assert report.ended == "shutdown" and report.cycles == 150
    assert report.timely == 150 and report.late == 0 and set(responder.delays) == {0}
    np.testing.assert_array_equal(report.t, np.arange(150) * CYCLE)
    np.testing.assert_array_equal(report.send_lateness_s, 0.0)
    state = initial_axis_state(RSI_START_Q, 2)
    for k, correction in enumerate(responder.sent):
        np.testing.assert_array_equal(report.q_setpoint[k], state.q_setpoint)
        np.testing.assert_array_equal(report.q_actual[k], state.history[0])
        state, clamps = controller_cycle(state, correction, RSI_START_Q, WINDOW, KR6_LIMITS, CYCLE)
        assert not clamps.any
    # AIPos two cycles behind ASPos.
    np.testing.assert_array_equal(report.q_actual[2:], report.q_setpoint[:-2])


def test_lockstep_ends_by_timeout_when_a_reply_never_comes() -> None:
    report, responder = _run(
        lambda i, rob: None if i >= 20 else (np.zeros(6), None),
        100,
        lockstep=True,
        lockstep_timeout_s=0.2,
    )
    assert report.ended == "timeout" and report.cycles == 21 and report.late == 1
    assert report.timely == 20 and set(responder.delays) == {0}


def test_acceleration_steps_are_counted_but_not_a_held_cycle() -> None:
    """A1 starts moving at 2e-4 rad per cycle (within a_max * cycle**2 = 3.5e-4 rad from rest);
    reply 20 is lost, so the set point stands still for a cycle (not counted: the controller's
    own doing), and reply 21 then asks for two steps at once, 4e-4 rad after a standstill:
    one acceleration step, counted at cycle 21."""
    step = 2e-4
    assert step < KR6_LIMITS.a_max[0] * CYCLE**2 < 2 * step

    def policy(i: int, rob):
        return (np.array([step * max(i - 9, 0), 0, 0, 0, 0, 0]), None)

    report, _ = _run(policy, 40, lockstep=True, faults={20: "drop_sen"})
    assert report.ended == "shutdown" and report.late == 1
    assert report.accel_violations == 1 and report.limit_violations == 0
    assert np.flatnonzero(report.violation_mask) == [21] and report.violation_mask[21] == 8


# ------------------------------------------------------------------- the controller model


def _one_cycle(correction, q_start=RSI_START_Q, q_setpoint=None):
    """One cycle from a state whose set point is ``q_setpoint`` (default the start pose)."""
    q_sp = np.asarray(q_start if q_setpoint is None else q_setpoint, dtype=float)
    state = AxisState(q_sp, np.tile(q_sp, (2, 1)), np.zeros(6))
    return controller_cycle(state, correction, q_start, WINDOW, KR6_LIMITS, CYCLE)


@pytest.mark.parametrize("lag", [0, 1, 2])
def test_model_actual_axes_follow_the_set_point_lag_cycles_late(lag: int) -> None:
    state = initial_axis_state(RSI_START_Q, lag)
    assert state.history.shape == (lag + 1, 6) and state.lag_cycles == lag
    set_points, actual = [], []
    for k in range(12):
        set_points.append(state.q_setpoint.copy())
        actual.append(state.q_actual.copy())
        correction = np.full(6, 1e-3) * k  # 0.25 rad/s on every axis: no clamp
        state, clamps = controller_cycle(state, correction, RSI_START_Q, WINDOW, KR6_LIMITS, CYCLE)
        assert not clamps.any
    set_points, actual = np.array(set_points), np.array(actual)
    np.testing.assert_array_equal(actual[lag:], set_points[: len(set_points) - lag])
    np.testing.assert_array_equal(actual[:lag], np.tile(RSI_START_Q, (lag, 1)))
    # Absolute corrections: the set point of cycle k is the start pose plus reply k - 1.
    np.testing.assert_allclose(set_points[5], RSI_START_Q + 4e-3, rtol=0, atol=1e-15)


def test_model_window_flag_fires_exactly_when_the_window_binds() -> None:
    edge = RSI_START_Q + np.array([WINDOW, 0, 0, 0, 0, 0])  # already at the window's edge
    for excess, fires in ((0.5 * TOL, False), (1.5 * TOL, True)):
        correction = np.array([WINDOW + excess, 0, 0, 0, 0, 0])
        state, clamps = _one_cycle(correction, q_setpoint=edge)
        assert (clamps.window, clamps.joint_limit, clamps.speed) == (fires, False, False)
        assert clamps.any == fires
        np.testing.assert_array_equal(state.q_setpoint, edge)  # clipped to +w either way
        np.testing.assert_array_equal(state.correction, correction)  # held as sent


def test_model_joint_limit_flag_fires_exactly_when_the_limit_binds() -> None:
    q_start = RSI_START_Q.copy()
    q_start[0] = KR6_LIMITS.q_max[0] - 0.1  # A1 0.1 rad below its limit
    at_limit = q_start + np.array([0.1, 0, 0, 0, 0, 0])
    for excess, fires in ((0.5 * TOL, False), (1.5 * TOL, True)):
        state, clamps = _one_cycle(np.array([0.1 + excess, 0, 0, 0, 0, 0]), q_start, at_limit)
        assert (clamps.window, clamps.joint_limit, clamps.speed) == (False, fires, False)
        np.testing.assert_allclose(state.q_setpoint[0], KR6_LIMITS.q_max[0], rtol=0, atol=1e-15)


def test_model_window_is_applied_before_the_joint_limits() -> None:
    # A2 at the ready pose (19.9 deg) plus the full +90 deg window passes its 45 deg limit.
    start_a2 = RSI_START_Q[1]
    q_sp = RSI_START_Q.copy()
    q_sp[1] = KR6_LIMITS.q_max[1] - 0.5 * STEP_MAX[1]
    state, clamps = _one_cycle(np.array([0, 2.0, 0, 0, 0, 0]), q_setpoint=q_sp)
    assert start_a2 + WINDOW > KR6_LIMITS.q_max[1]
    assert clamps.window and clamps.joint_limit and not clamps.speed
    assert state.q_setpoint[1] == KR6_LIMITS.q_max[1]


def test_model_speed_flag_fires_exactly_when_the_step_binds() -> None:
    for excess, fires in ((0.5 * TOL, False), (1.5 * TOL, True)):
        correction = np.array([STEP_MAX[0] + excess, 0, 0, 0, 0, 0])
        state, clamps = _one_cycle(correction)
        assert (clamps.window, clamps.joint_limit, clamps.speed) == (False, False, fires)
        # The step is clipped either way; only beyond the tolerance does it count.
        expected = RSI_START_Q[0] + STEP_MAX[0]
        np.testing.assert_allclose(state.q_setpoint[0], expected, rtol=0, atol=1e-15)


def test_model_none_holds_the_correction_in_force() -> None:
    """A late cycle (None) keeps the last reply's correction: the set point goes on towards it
    at the speed limit and stops there (hold last value, not a jump back to the start pose)."""
    state = initial_axis_state(RSI_START_Q, 1)
    correction = np.array([3.0 * STEP_MAX[0], 0, 0, 0, 0, 0])
    a1, speed = [], []
    for reply in (correction, None, None, None):
        state, clamps = controller_cycle(state, reply, RSI_START_Q, WINDOW, KR6_LIMITS, CYCLE)
        np.testing.assert_array_equal(state.correction, correction)
        a1.append(state.q_setpoint[0] - RSI_START_Q[0])
        speed.append(clamps.speed)
    np.testing.assert_allclose(np.array(a1) / STEP_MAX[0], [1, 2, 3, 3], rtol=0, atol=1e-12)
    assert speed == [True, True, False, False]
    # The axes (history[0]) have caught up with the set point, to float rounding.
    np.testing.assert_allclose(state.history[0], state.history[1], rtol=0, atol=1e-15)


def test_model_acceleration_flag_fires_exactly_beyond_a_max() -> None:
    a_step = KR6_LIMITS.a_max[0] * CYCLE**2
    for excess, fires in ((0.5 * ACCEL_TOLERANCE_RAD, False), (1.5 * ACCEL_TOLERANCE_RAD, True)):
        state = initial_axis_state(RSI_START_Q, 1)  # at rest
        _, flags = controller_cycle(
            state,
            np.array([a_step + excess, 0, 0, 0, 0, 0]),
            RSI_START_Q,
            WINDOW,
            KR6_LIMITS,
            CYCLE,
        )
        assert flags.accel == fires and not flags.any  # no clamp: it is passed on
    held = initial_axis_state(RSI_START_Q, 1)
    moving, _ = controller_cycle(held, np.full(6, 1e-4), RSI_START_Q, WINDOW, KR6_LIMITS, CYCLE)
    np.testing.assert_allclose(moving.step, 1e-4)
    stopped, flags = controller_cycle(moving, None, RSI_START_Q, WINDOW, KR6_LIMITS, CYCLE)
    assert not flags.accel  # a held cycle is never an acceleration step of the PC's
    np.testing.assert_array_equal(stopped.step, 0.0)


def test_model_state_is_immutable_and_checked() -> None:
    state = initial_axis_state(RSI_START_Q, 1)
    with pytest.raises(ValueError):
        state.q_setpoint[0] = 1.0  # read-only array
    with pytest.raises(ValueError, match="shape"):
        AxisState(np.zeros(5), np.zeros((1, 6)), np.zeros(6))
    with pytest.raises(ValueError, match="lag_cycles"):
        initial_axis_state(RSI_START_Q, -1)
