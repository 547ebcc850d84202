"""A KUKA RSI controller emulator for tests, notebooks and users without a robot.

It behaves like the controller side of RSI as open drivers describe it (FACTS.md, "KUKA RSI"):

- every ``cycle_s`` (4 ms, or 12 ms in the IPO mode) it sends one ``<Rob Type="KUKA">`` datagram
  to the PC (the driver's address) with the actual and set-point axis angles, the Cartesian
  flange pose, ``Delay`` and a cycle counter ``IPOC`` (by default it grows by the cycle in ms, 4
  or 12, per cycle; ``ipoc_increment=1`` counts cycles);
- a reply counts as on time when a valid ``<Sen>`` with the same IPOC arrives before the reply
  deadline (``reply_deadline_s``, default one cycle); otherwise the cycle is late and the last
  correction is held (the AXISCORR "hold last value" option);
- ``Delay`` reports late cycles by ``delay_rule``: "consecutive" (it falls back to 0 when a timely
  reply arrives) or "cumulative" (all late cycles so far; it never falls back), as controllers
  and public simulators differ; either way, when ``timeout_cycles`` (100, 0.4 s at 4 ms) late
  cycles come in a row RSI ends with reason "timeout";
- corrections are absolute (AXISCORR absolute mode): set point = start pose + AK. They are clamped
  to the correction window (``+- correction_window_rad``, AXISCORR limits), to the software joint
  limits and to the per-cycle step the axis speed limits allow. Each clamp is counted as a limit
  violation; with ``stop_on_violation`` (the AXISCORRMON monitor) RSI ends with reason "limit";
- ``Stop=1`` in a reply ends RSI with reason "stop";
- the actual axis angles follow the set point ``lag_cycles`` cycles late (the servo lag), which is
  the tracking error this controller model allows;
- acceleration steps (a timely reply changing the set-point step by more than ``a_max *
  cycle_s**2``) are counted, not clamped.

Controller variants (``EmulatorConfig``), each seen on some controller, configuration or public
simulator: the root's type attribute spelled ``Type`` or ``TYPE`` (``type_attribute``); ASPos not
sent (``send_aspos=False``); the two Delay rules; IPOC increments of 1 or of the cycle in ms; 4 and
12 ms cycles; and ``resend_ipoc``: after a missing reply the next cycle re-sends the same datagram
(same IPOC, same bytes) instead of a new one, until a reply comes or the timeout rule ends RSI.

The per-cycle rule (absolute corrections, the three clamps, the servo lag) is
:func:`~ttdrake.hardware.rsi_controller_model.controller_cycle`; this module adds the network,
the clock and the fault injection around it. RSI starts from :data:`RSI_START_Q`, the ready pose
(the KRL program moves the arm there with a PTP before RSI_ON).

Lock-step mode (``EmulatorConfig.lockstep``), as some controller simulators offer: the emulator
does not follow the wall clock. After the ``<Rob>`` of cycle k it waits for the reply with that
IPOC for as long as it takes (up to ``lockstep_timeout_s``, after which RSI ends with reason
"timeout"), applies it and sends the next ``<Rob>`` at once. The recorded cycle times are ``k *
cycle_s``, so with a lock-step :class:`~ttdrake.hardware.rsi_driver.RsiDriver` a run is the same
whatever the thread scheduling.

The emulator also injects faults on its own side of the link at given cycles (for the soak
benchmark and the tests): dropped, duplicated, reordered, malformed (truncated or NaN-bearing) and
oversized datagrams, and dropped replies. In lock-step a fault that withholds the datagram
(dropped, malformed, NaN, oversized: the driver must not answer it) makes its cycle late at once,
without waiting, and a dropped reply is received and discarded (late; with ``resend_ipoc`` the
datagram is re-sent at once instead): every cycle's outcome is decided by the fault schedule, not
by the scheduling of the threads, and a wrong reply to a withheld datagram still shows up (as a
stale reply in the next cycle).

This module does not import pydrake, so it starts quickly in a separate process.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import signal
import socket
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from ttdrake.hardware.kr6_limits import KR6_LIMITS, JointLimits, flange_pose, kuka_abc
from ttdrake.hardware.rsi_controller_model import controller_cycle, initial_axis_state
from ttdrake.hardware.rsi_messages import (
    CartesianPose,
    RobMessage,
    RsiMessageError,
    SenMessage,
    build_rob,
    parse_sen,
)
from ttdrake.hardware.udp import enable_rx_timestamps, recv_timestamped
from ttdrake.kinematics.kr6 import Q_READY

#: The default RSI start pose (rad): the ready pose, where the KRL program's PTP leaves the arm
#: before RSI_ON, so the +-90 deg correction window is centred on the poses the planner commands.
RSI_START_Q = Q_READY.copy()
RSI_START_Q.setflags(write=False)
#: A second pose (rad), not the start pose: upper arm up, forearm horizontal (RIst X=445 mm,
#: Z=890 mm). Kept only for tests/hardware/test_rsi_guard.py, whose cases are written for its
#: geometry (A2 at -90 deg, so its window reaches -180 deg inside the -190 deg joint limit; the
#: fence case swings the upper arm forward and down from it).
HOME_Q = np.deg2rad([0.0, -90.0, 90.0, 0.0, 0.0, 0.0])
EMULATOR_FAULTS = (
    "drop_rob",
    "drop_sen",
    "duplicate",
    "reorder",
    "malformed",
    "nan_field",
    "oversized",
)
#: Faults that withhold the datagram from the driver: no reply can come for their cycle.
WITHHELD_FAULTS = ("drop_rob", "malformed", "nan_field", "oversized")
DELAY_RULES = ("consecutive", "cumulative")


@dataclass
class EmulatorConfig:
    """Controller-side settings of the emulated RSI context (SI units)."""

    driver_host: str = "127.0.0.1"  #: the PC's address (where the driver listens)
    driver_port: int = 49152  #: the PC's UDP port (the RSI ETHERNET object's port)
    bind_host: str = "127.0.0.1"  #: the controller's own address
    bind_port: int = 0  #: the controller's own port, 0 for any
    cycle_s: float = 0.004  #: interpolation cycle (s): 0.004 IPO_FAST or 0.012
    reply_deadline_s: float | None = None  #: reply must arrive within this (s); None: one cycle
    timeout_cycles: int = 100  #: consecutive late cycles that end RSI
    q_start: list[float] = field(default_factory=lambda: RSI_START_Q.tolist())  #: start pose (rad)
    correction_window_rad: float = float(np.deg2rad(90.0))  #: AXISCORR +- limit (rad)
    lag_cycles: int = 1  #: actual axes follow the set point this many cycles late
    sen_type: str = "ImFree"  #: expected Type of <Sen> replies
    ipoc_start: int = 1000  #: first IPOC value
    ipoc_increment: int | None = None  #: IPOC growth per cycle; None: the cycle in ms (4 or 12)
    delay_rule: str = "consecutive"  #: Delay counts "consecutive" or "cumulative" late cycles
    type_attribute: str = "Type"  #: spelling of the <Rob> type attribute: "Type" or "TYPE"
    send_aspos: bool = True  #: send ASPos (some RSI configurations do not)
    #: after a missing reply, re-send the same datagram (IPOC) instead of a new one
    resend_ipoc: bool = False
    stop_on_violation: bool = True  #: end RSI when a correction needed clamping (AXISCORRMON)
    history_cycles: int = 200_000  #: how many cycles of axis history to record
    max_cycles: int | None = None  #: end the run ("shutdown") after this many cycles
    faults: dict[int, str] = field(default_factory=dict)  #: cycle index -> fault to inject
    realtime_priority: int | None = None  #: SCHED_FIFO priority of the loop (needs rights)
    limits: JointLimits = field(default_factory=lambda: KR6_LIMITS)
    #: lock-step: no wall clock; wait for each cycle's reply, then send the next <Rob> at once
    lockstep: bool = False
    lockstep_timeout_s: float = 10.0  #: lock-step: longest wait for a reply before "timeout" (s)

    def __post_init__(self) -> None:
        bad = set(self.faults.values()) - set(EMULATOR_FAULTS)
        if bad:
            raise ValueError(f"unknown emulator faults {sorted(bad)}; known: {EMULATOR_FAULTS}")
        if self.delay_rule not in DELAY_RULES:
            raise ValueError(f"delay_rule must be one of {DELAY_RULES}, got {self.delay_rule!r}")
        if self.type_attribute not in ("Type", "TYPE"):
            raise ValueError(f"type_attribute must be Type or TYPE, got {self.type_attribute!r}")
        if self.ipoc_increment is not None and self.ipoc_increment < 1:
            raise ValueError("ipoc_increment must be >= 1")
        if self.lockstep_timeout_s <= 0.0:
            raise ValueError("lockstep_timeout_s must be positive")
        if self.timeout_cycles < 1 or self.lag_cycles < 0 or self.cycle_s <= 0.0:
            raise ValueError("timeout_cycles >= 1, lag_cycles >= 0 and cycle_s > 0 are required")


@dataclass
class EmulatorReport:
    """What the emulated controller saw. Times on ``time.monotonic`` (s), angles in rad; in
    lock-step the cycle times ``t`` are the controller's own clock, ``k * cycle_s``."""

    cycles: int = 0  #: <Rob> cycles run
    timely: int = 0  #: cycles answered in time
    late: int = 0  #: cycles without a timely reply
    max_consecutive_late: int = 0  #: longest run of late cycles (the Delay value)
    stale_replies: int = 0  #: replies that carried an old or unknown IPOC
    late_replies: int = 0  #: replies with the right IPOC that arrived after the deadline
    bad_replies: int = 0  #: replies refused by the strict parser or with a wrong Type
    window_violations: int = 0  #: corrections clamped to the correction window
    joint_limit_violations: int = 0  #: set points clamped to the joint limits
    speed_violations: int = 0  #: set point steps clamped to the axis speed limits
    accel_violations: int = 0  #: timely replies that changed the set-point step beyond a_max
    resent: int = 0  #: datagrams re-sent with the IPOC of a cycle that got no reply
    schedule_slips: int = 0  #: times the emulator itself fell a cycle behind its schedule
    q_setpoint_last: list[float] = field(default_factory=list)  #: latest ASPos (rad)
    realtime: bool = False  #: the loop ran with SCHED_FIFO priority
    ended: str | None = None  #: None while running; "timeout", "stop", "limit" or "shutdown"
    round_trip_ms: list[float] = field(default_factory=list)  #: send -> timely reply (ms)
    faults_injected: dict[str, int] = field(default_factory=dict)
    t: np.ndarray = field(default_factory=lambda: np.zeros(0))  #: send time of each cycle (s)
    q_setpoint: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))  #: ASPos (rad)
    q_actual: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))  #: AIPos (rad)
    timely_mask: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  #: per cycle
    send_lateness_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  #: send - schedule
    #: per cycle: bit 1 window, 2 joint limit, 4 speed, 8 acceleration violation
    violation_mask: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))

    @property
    def limit_violations(self) -> int:
        """Clamped corrections: window, joint limit and speed (acceleration steps are apart)."""
        return self.window_violations + self.joint_limit_violations + self.speed_violations


#: The per-cycle history arrays of :class:`EmulatorReport`.
_HISTORY_FIELDS = (
    "t",
    "q_setpoint",
    "q_actual",
    "timely_mask",
    "send_lateness_s",
    "violation_mask",
)


class RsiEmulator:
    """The emulated controller. ``start()`` runs it in a thread until RSI ends or ``stop()``."""

    def __init__(self, config: EmulatorConfig) -> None:
        self.config = config
        self.report = EmulatorReport()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((config.bind_host, config.bind_port))
        enable_rx_timestamps(self._sock)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        n = config.history_cycles
        self._t = np.zeros(n)
        self._q_sp = np.zeros((n, 6))
        self._q_act = np.zeros((n, 6))
        self._timely = np.zeros(n, dtype=bool)
        self._send_late = np.zeros(n)
        self._violations = np.zeros(n, dtype=np.int8)
        self._rng = np.random.default_rng(0)

    @property
    def address(self) -> tuple[str, int]:
        """The emulator's own (host, port)."""
        return self._sock.getsockname()

    def start(self) -> RsiEmulator:
        self._thread = threading.Thread(target=self.run, name="rsi-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> EmulatorReport:
        """Stop the emulator (reason "shutdown" if RSI was still running) and return its report."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        return self.snapshot()

    def wait(self, timeout_s: float) -> bool:
        """Block until RSI ends or ``timeout_s`` passes; True when it ended."""
        if self._thread is not None:
            self._thread.join(timeout_s)
            return not self._thread.is_alive()
        return True

    def snapshot(self) -> EmulatorReport:
        """A copy of the report with the recorded history so far."""
        with self._lock:
            r = self.report
            n = min(r.cycles, self.config.history_cycles)
            return EmulatorReport(
                **{
                    k: (list(v) if isinstance(v, list) else dict(v) if isinstance(v, dict) else v)
                    for k, v in r.__dict__.items()
                    if k not in _HISTORY_FIELDS
                },
                violation_mask=self._violations[:n].copy(),
                timely_mask=self._timely[:n].copy(),
                send_lateness_s=self._send_late[:n].copy(),
                t=self._t[:n].copy(),
                q_setpoint=self._q_sp[:n].copy(),
                q_actual=self._q_act[:n].copy(),
            )

    def run(self, duration_s: float | None = None) -> EmulatorReport:
        """Run the controller loop in the calling thread until RSI ends, ``stop()`` or the
        duration (s; of controller time, ``k * cycle_s``, in lock-step) passes. Returns the
        report."""
        cfg = self.config
        if cfg.realtime_priority is not None:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.realtime_priority))
            except (OSError, AttributeError):
                self.report.realtime = False
            else:
                self.report.realtime = True
        dest = (cfg.driver_host, cfg.driver_port)
        deadline_s = cfg.cycle_s if cfg.reply_deadline_s is None else cfg.reply_deadline_s
        if cfg.lockstep:
            deadline_s = cfg.lockstep_timeout_s
        q_start = np.asarray(cfg.q_start, dtype=float)
        axes = initial_axis_state(q_start, cfg.lag_cycles)
        increment = cfg.ipoc_increment or max(1, int(round(cfg.cycle_s * 1000.0)))
        consecutive_late = 0
        total_late = 0
        previous_datagram = b""
        resend: tuple[int, bytes] | None = None  # (IPOC, datagram) to re-send this cycle
        t0 = time.monotonic()
        k = 0
        rep = self.report
        sock = self._sock
        try:
            while not self._stop.is_set():
                # The schedule: the wall clock, or in lock-step the controller's own cycle clock.
                t_send = k * cfg.cycle_s if cfg.lockstep else t0 + k * cfg.cycle_s
                if duration_s is not None and k * cfg.cycle_s >= duration_s:
                    break
                if cfg.max_cycles is not None and k >= cfg.max_cycles:
                    break
                if not cfg.lockstep:
                    wait = t_send - time.monotonic()
                    if wait > 0:
                        time.sleep(wait)
                    elif wait < -cfg.cycle_s:
                        # This process was not scheduled for more than a cycle (a real
                        # controller never is): move the schedule on rather than send a burst.
                        t0 -= wait
                        t_send -= wait
                        rep.schedule_slips += 1
                q_sp = axes.q_setpoint
                q_act = axes.q_actual
                fault = cfg.faults.get(k)
                if resend is not None:
                    ipoc, datagram = resend
                    rep.resent += 1
                else:
                    ipoc = cfg.ipoc_start + k * increment
                    delay = consecutive_late if cfg.delay_rule == "consecutive" else total_late
                    datagram = self._rob(ipoc, q_act, q_sp, delay)
                t_sent = time.monotonic()
                self._send_with_fault(sock, dest, datagram, previous_datagram, fault)
                previous_datagram = datagram
                # withheld: no reply can come for this cycle (a wrong one shows up later)
                withheld = fault in WITHHELD_FAULTS or fault == "drop_sen"
                if cfg.lockstep and fault in WITHHELD_FAULTS:
                    reply = None  # late at once
                else:
                    reply = self._await_reply(sock, ipoc, t_sent + deadline_s, fault == "drop_sen")
                    if reply is None and cfg.lockstep and fault == "drop_sen" and cfg.resend_ipoc:
                        sock.sendto(datagram, dest)  # lock-step: re-send at once
                        rep.resent += 1
                        withheld = False
                        reply = self._await_reply(sock, ipoc, time.monotonic() + deadline_s, False)
                with self._lock:
                    if k < cfg.history_cycles:
                        self._t[k] = t_send if cfg.lockstep else t_sent
                        self._q_sp[k] = q_sp
                        self._q_act[k] = q_act
                        self._timely[k] = reply is not None
                        self._send_late[k] = 0.0 if cfg.lockstep else t_sent - t_send
                    rep.cycles = k + 1
                    rep.q_setpoint_last = q_sp.tolist()
                    if fault is not None:
                        rep.faults_injected[fault] = rep.faults_injected.get(fault, 0) + 1
                    if reply is None:
                        if cfg.lockstep and self._stop.is_set():
                            break  # stopped while waiting: "shutdown", not a late cycle
                        consecutive_late += 1
                        total_late += 1
                        rep.late += 1
                        rep.max_consecutive_late = max(rep.max_consecutive_late, consecutive_late)
                        timed_out = cfg.lockstep and not withheld  # waited lockstep_timeout_s
                        if consecutive_late >= cfg.timeout_cycles or timed_out:
                            rep.ended = "timeout"
                            break
                        correction = None  # hold the correction in force
                        resend = (ipoc, datagram) if cfg.resend_ipoc and not cfg.lockstep else None
                    else:
                        msg, t_reply = reply
                        rep.timely += 1
                        consecutive_late = 0
                        resend = None
                        rep.round_trip_ms.append((t_reply - t_sent) * 1000.0)
                        correction = msg.correction
                        if msg.stop:
                            rep.ended = "stop"
                            break
                    axes, clamps = controller_cycle(
                        axes,
                        correction,
                        q_start,
                        cfg.correction_window_rad,
                        cfg.limits,
                        cfg.cycle_s,
                    )
                    rep.window_violations += clamps.window
                    rep.joint_limit_violations += clamps.joint_limit
                    rep.speed_violations += clamps.speed
                    rep.accel_violations += clamps.accel
                    if k < cfg.history_cycles:
                        self._violations[k] = (
                            clamps.window + 2 * clamps.joint_limit + 4 * clamps.speed
                        ) + 8 * clamps.accel
                    if clamps.any and cfg.stop_on_violation:
                        rep.ended = "limit"
                        break
                k += 1
        finally:
            with self._lock:
                if rep.ended is None:
                    rep.ended = "shutdown"
            sock.close()
        return self.snapshot()

    def _rob(self, ipoc: int, q_act: np.ndarray, q_sp: np.ndarray, delay: int) -> bytes:
        """The <Rob> datagram of a cycle, in this controller variant's dialect."""
        cfg = self.config
        p, R = flange_pose(q_act)
        p_sp, R_sp = flange_pose(q_sp)
        return build_rob(
            RobMessage(
                ipoc=ipoc,
                q_actual=q_act,
                q_setpoint=q_sp if cfg.send_aspos else None,
                delay=delay,
                X_actual=CartesianPose(p=p, abc=kuka_abc(R)),
                X_setpoint=CartesianPose(p=p_sp, abc=kuka_abc(R_sp)),
                type_attribute=cfg.type_attribute,
            )
        )

    def _send_with_fault(
        self,
        sock: socket.socket,
        dest: tuple[str, int],
        datagram: bytes,
        previous: bytes,
        fault: str | None,
    ) -> None:
        if fault == "drop_rob":
            return
        if fault == "malformed":
            cut = int(self._rng.integers(10, len(datagram) - 5))
            sock.sendto(datagram[:cut], dest)
            return
        if fault == "nan_field":
            sock.sendto(datagram.replace(b'A1="', b'A1="nan', 1), dest)
            return
        if fault == "oversized":
            padding = b"<Pad>" + b"0" * 1100 + b"</Pad>"
            sock.sendto(datagram.replace(b"</Rob>", padding + b"</Rob>"), dest)
            return
        sock.sendto(datagram, dest)
        if fault == "duplicate":
            sock.sendto(datagram, dest)
        elif fault == "reorder" and previous:
            sock.sendto(previous, dest)

    def _await_reply(
        self, sock: socket.socket, ipoc: int, deadline: float, drop: bool
    ) -> tuple[SenMessage, float] | None:
        """The first valid reply with ``ipoc`` received (kernel time) before ``deadline``
        (monotonic s), with its receive time; None when the cycle is late."""
        rep = self.report
        while True:
            remaining = deadline - time.monotonic()
            # Wait in slices so that stop() ends a long (lock-step) wait promptly.
            sock.settimeout(min(max(remaining, 0.0), 0.05))
            try:
                data, _, t_rx = recv_timestamped(sock)
            except (TimeoutError, BlockingIOError, InterruptedError):
                if remaining > 0.05 and not self._stop.is_set():
                    continue
                return None
            except OSError:
                return None
            try:
                msg = parse_sen(data)
            except RsiMessageError:
                rep.bad_replies += 1
                continue
            if msg.sen_type != self.config.sen_type:
                rep.bad_replies += 1
                continue
            if msg.ipoc != ipoc:
                rep.stale_replies += 1
                continue
            if t_rx > deadline:
                rep.late_replies += 1
                return None
            if drop:
                return None  # received and discarded: as if it had never come
            return msg, t_rx


def _process_main(config: EmulatorConfig, duration_s: float | None, queue: mp.Queue) -> None:
    emulator = RsiEmulator(config)
    queue.put(("address", emulator.address))
    try:
        report = emulator.run(duration_s)
    except KeyboardInterrupt:
        report = emulator.snapshot()
    queue.put(("report", report))


class EmulatorProcess:
    """Runs an :class:`RsiEmulator` in a separate process (so it does not share the GIL with the
    driver, as a real controller would not). ``stop()`` waits for the process and returns its
    report."""

    def __init__(self, config: EmulatorConfig, duration_s: float | None = None) -> None:
        ctx = mp.get_context("spawn")
        self._queue: mp.Queue = ctx.Queue()
        self._process = ctx.Process(
            target=_process_main, args=(config, duration_s, self._queue), daemon=True
        )
        self._process.start()
        t_end = time.monotonic() + 60.0
        while True:
            try:
                kind, self.address = self._queue.get(timeout=0.2)
                break
            except queue.Empty:
                if not self._process.is_alive() or time.monotonic() > t_end:
                    raise RuntimeError("the emulator process did not start") from None
        assert kind == "address"

    def join(self, timeout_s: float) -> EmulatorReport | None:
        """Wait up to ``timeout_s`` for the run to end; its report, or None if still running."""
        try:
            kind, report = self._queue.get(timeout=timeout_s)
        except queue.Empty:
            return None
        self._process.join(1.0)
        return report

    def stop(self, timeout_s: float = 5.0) -> EmulatorReport | None:
        """Interrupt the run (SIGINT ends it as "shutdown") and return the report."""
        if self._process.is_alive():
            os.kill(self._process.pid, signal.SIGINT)
        report = self.join(timeout_s)
        if self._process.is_alive():
            self._process.terminate()
        return report
