"""A KUKA RSI controller emulator for tests, notebooks and users without a robot.

It behaves like the controller side of RSI as open drivers describe it (FACTS.md, "KUKA RSI"):

- every ``cycle_s`` (4 ms) it sends one ``<Rob Type="KUKA">`` datagram to the PC (the driver's
  address) with the actual and set-point axis angles, the Cartesian flange pose, ``Delay`` and a
  cycle counter ``IPOC`` (milliseconds, so it grows by 4 per cycle);
- a reply counts as on time when a valid ``<Sen>`` with the same IPOC arrives before the reply
  deadline (``reply_deadline_s``, default one cycle); otherwise the cycle is late and the last
  correction is held (the AXISCORR "hold last value" option);
- ``Delay`` reports the number of *consecutive* late cycles; it falls back to 0 when a timely reply
  arrives; when it reaches ``timeout_cycles`` (100, 0.4 s at 4 ms) RSI ends with reason "timeout";
- corrections are absolute (AXISCORR absolute mode): set point = start pose + AK. They are clamped
  to the correction window (``+- correction_window_rad``, AXISCORR limits), to the software joint
  limits and to the per-cycle step the axis speed limits allow. Each clamp is counted as a limit
  violation; with ``stop_on_violation`` (the AXISCORRMON monitor) RSI ends with reason "limit";
- ``Stop=1`` in a reply ends RSI with reason "stop";
- the actual axis angles follow the set point ``lag_cycles`` cycles late (the servo lag), which is
  the tracking error this controller model allows.

The per-cycle rule (absolute corrections, the three clamps, the servo lag) is
:func:`~ttdrake.hardware.rsi_controller_model.controller_cycle`; this module adds the network,
the clock and the fault injection around it. RSI starts from :data:`RSI_START_Q`, the ready pose
(the KRL program moves the arm there with a PTP before RSI_ON).

Lock-step mode (``EmulatorConfig.lockstep``), as some controller simulators offer: the emulator
does not follow the wall clock. After the ``<Rob>`` of cycle k it waits for the reply with that
IPOC for as long as it takes (up to ``lockstep_timeout_s``, after which RSI ends with reason
"timeout"), applies it and sends the next ``<Rob>`` at once. Every cycle is on time (Delay stays
0) and the recorded cycle times are ``k * cycle_s``, so with a lock-step
:class:`~ttdrake.hardware.rsi_driver.RsiDriver` a run is the same whatever the thread scheduling.

The emulator also injects faults on its own side of the link at given cycles (for the soak
benchmark): dropped, duplicated, reordered, malformed (truncated or NaN-bearing) and oversized
datagrams, and dropped replies.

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
#: Faults that still leave every cycle a valid reply (the driver ignores the stale copies).
LOCKSTEP_FAULTS = ("duplicate", "reorder")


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
        withheld = set(self.faults.values()) - set(LOCKSTEP_FAULTS)
        if self.lockstep and withheld:
            # Each of these leaves a cycle without a valid reply, which in lock-step is a wait
            # of lockstep_timeout_s followed by the end of RSI: never what a test wants.
            raise ValueError(
                f"faults {sorted(withheld)} withhold a datagram or its reply and would end a "
                f"lock-step run by its timeout; lock-step allows only {LOCKSTEP_FAULTS}"
            )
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

    @property
    def limit_violations(self) -> int:
        return self.window_violations + self.joint_limit_violations + self.speed_violations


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
                    if k not in ("t", "q_setpoint", "q_actual", "timely_mask", "send_lateness_s")
                },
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
        consecutive_late = 0
        previous_datagram = b""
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
                ipoc = cfg.ipoc_start + int(round(k * cfg.cycle_s * 1000.0))
                q_sp = axes.q_setpoint
                q_act = axes.q_actual
                p, R = flange_pose(q_act)
                p_sp, R_sp = flange_pose(q_sp)
                datagram = build_rob(
                    RobMessage(
                        ipoc=ipoc,
                        q_actual=q_act,
                        q_setpoint=q_sp,
                        delay=consecutive_late,
                        X_actual=CartesianPose(p=p, abc=kuka_abc(R)),
                        X_setpoint=CartesianPose(p=p_sp, abc=kuka_abc(R_sp)),
                    )
                )
                fault = cfg.faults.get(k)
                t_sent = time.monotonic()
                self._send_with_fault(sock, dest, datagram, previous_datagram, fault)
                previous_datagram = datagram
                reply = self._await_reply(sock, ipoc, t_sent + deadline_s, fault == "drop_sen")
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
                        rep.late += 1
                        rep.max_consecutive_late = max(rep.max_consecutive_late, consecutive_late)
                        if consecutive_late >= cfg.timeout_cycles or cfg.lockstep:
                            rep.ended = "timeout"
                            break
                        correction = None  # hold the correction in force
                    else:
                        msg, t_reply = reply
                        rep.timely += 1
                        consecutive_late = 0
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
                continue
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
