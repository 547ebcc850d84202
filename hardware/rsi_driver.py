"""The KUKA RSI driver: a UDP server in its own thread that answers every controller cycle.

The controller sends one ``<Rob>`` datagram every 4 ms and expects the matching ``<Sen>`` reply
within the cycle; a run of late cycles ends RSI (FACTS.md, "KUKA RSI"). The driver therefore runs
outside the Drake Simulator's pace, in a thread that only waits on the socket: the diagram hands it
joint commands with :meth:`RsiDriver.set_command` and reads :meth:`RsiDriver.state`; whatever the
diagram does, every datagram gets an answer computed from the freshest usable command.

Each cycle the driver

1. parses the datagram strictly (:mod:`ttdrake.hardware.rsi_messages`); a refused datagram gets no
   reply (the controller holds the last correction) and its reason is counted and logged;
2. ignores duplicated or reordered datagrams (IPOC not newer than the last one answered);
3. starts a new RSI session on the first datagram, and after a silence unless the controller
   evidently kept the old one (see ``_is_new_session``): the set point ASPos at the start of a
   session is the origin of the absolute corrections;
4. shapes the command with :class:`~ttdrake.hardware.rsi_guard.MotionGuard` (joint limits,
   correction window, workspace fence, speed override, per-cycle step, watchdog ramp-down);
5. replies ``AK = q_out - q_start`` (degrees in the XML), with ``Stop=1`` once a requested stop
   (shutdown, Ctrl-C, e-stop input) has ramped the arm to rest, and echoes IPOC.

Timing statistics (reply latency from the kernel receive stamp to the send, late replies, the
controller's Delay) are kept for :meth:`RsiDriver.stats`. All timestamps are ``time.monotonic``
seconds (but see lock-step); all angles are radians.

Lock-step (``RsiDriverConfig.lockstep``, with a lock-step controller such as the emulator's): the
driver's clock is virtual. Datagram k of a session (k from 0) has the time ``t_k = k *
guard.cycle_s``, used wherever the kernel receive time is used otherwise (command staleness and
interpolation, the stamps of the state), and it is answered only once the driver holds a command
stamped at or after ``t_k - command_delay_s`` (it waits up to ``lockstep_timeout_s``, then answers
as it would otherwise, so the watchdog ramps). A diagram whose context time is that virtual time
(:class:`~ttdrake.hardware.rsi_system.RsiArmSystem` sets the clock offset to 0) thus gets replies
computed from exactly the commands it has produced, whatever the scheduling of the threads, and
:meth:`RsiDriver.wait_for_time` gives it the state of a given cycle. Wall-clock rules stay on the
wall clock: the lost-controller silence (at least ``lockstep_timeout_s`` in lock-step, measured
from the reply, since the controller waits for us), the session gap and the stop timeout; the reply
latency is measured from the end of the wait. ``close()`` answers the cycles the diagram has fed
before it ramps down, so a lock-step run ends at the same cycle whenever ``close()`` comes.

The e-stop input is a software stop (ramp to rest, then end RSI). It is not a safety function: the
robot's safety circuit (the teach pendant's and the cell's e-stop buttons) must stay wired.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ttdrake.hardware.rsi_guard import HOLDING, GuardConfig, GuardCounters, MotionGuard
from ttdrake.hardware.rsi_messages import (
    RobMessage,
    RsiMessageError,
    SenMessage,
    build_sen,
    parse_rob,
)
from ttdrake.hardware.udp import enable_rx_timestamps, recv_timestamped

LOGGER = logging.getLogger(__name__)


@dataclass
class RsiDriverConfig:
    """Settings of the PC side of RSI (SI units)."""

    host: str = "0.0.0.0"  #: address to bind; the PC's address on the RSI network in production
    port: int = 49152  #: UDP port; must match the controller's RSI Ethernet configuration
    controller_host: str | None = None  #: accept datagrams only from this address (None: any)
    sen_type: str = "ImFree"  #: Type attribute of <Sen>; must match the controller's config
    guard: GuardConfig = field(default_factory=GuardConfig)  #: PC-side limits and watchdog
    lost_controller_s: float = 0.1  #: silence after which the controller counts as lost (s)
    session_gap_s: float = 1.0  #: silence after which Delay = 0 means a restarted RSI (s)
    #: the command is evaluated this long in the past, interpolating linearly between the two
    #: newest command samples by their timestamps (s); one command period removes the aliasing
    #: between the diagram's update times and the controller's cycle
    command_delay_s: float = 0.004
    stop_timeout_s: float = 3.0  #: longest ramp before Stop=1 is sent on shutdown (s)
    late_reply_s: float | None = None  #: reply latency counted as late (s); None: one cycle
    latency_samples: int = 1 << 18  #: how many recent latencies to keep for percentiles
    realtime_priority: int | None = None  #: SCHED_FIFO priority for the thread (needs rights)
    #: lock-step: virtual clock t_k = k * guard.cycle_s; answer datagram k once a command stamped
    #: >= t_k - command_delay_s is held (see the module docstring)
    lockstep: bool = False
    lockstep_timeout_s: float = 10.0  #: lock-step: longest wait for that command (s)


#: Two times closer than this (s) are the same instant: virtual times k * cycle_s and the
#: diagram's context times may differ by float rounding.
TIME_TOLERANCE_S = 1e-9
#: How many answered datagrams' states :meth:`RsiDriver.wait_for_time` can look back on.
ANSWERED_STATES = 64


@dataclass(frozen=True)
class DriverState:
    """A consistent snapshot of what the driver knows. Times: monotonic s (the virtual clock in
    lock-step); angles: rad."""

    connected: bool  #: a controller is sending datagrams
    session: int  #: RSI sessions seen so far (a restart of RSI starts a new one)
    mode: str  #: the guard's mode: tracking, resuming, ramping, holding, or "idle"
    ipoc: int  #: IPOC of the last datagram answered
    t_measured: float  #: kernel receive time of that datagram (its virtual time in lock-step)
    q_measured: np.ndarray  #: AIPos, actual axis angles
    q_setpoint: np.ndarray  #: ASPos, the controller's axis set point
    v_estimated: np.ndarray  #: joint velocity from successive AIPos (rad/s)
    q_start: np.ndarray  #: set point at RSI start (the origin of the absolute corrections)
    q_sent: np.ndarray  #: last commanded absolute joint position sent
    controller_delay: int  #: Delay D of the last datagram (consecutive late cycles)
    estop: bool  #: the e-stop input is latched
    stop_sent: bool  #: Stop=1 has been sent in this session


@dataclass(frozen=True)
class DriverStats:
    """Counters and timing of the driver since it started."""

    datagrams: int  #: datagrams received
    replies: int  #: replies sent
    rejected: dict[str, int]  #: refused datagrams by reason
    stale_datagrams: int  #: duplicated or reordered datagrams ignored
    sessions: int  #: RSI sessions
    lost_events: int  #: times the controller went silent
    late_replies: int  #: replies slower than late_reply_s
    latency_ms_p50: float  #: reply latency, median (ms)
    latency_ms_p99: float  #: reply latency, 99th percentile (ms)
    latency_ms_max: float  #: reply latency, worst (ms)
    max_controller_delay: int  #: largest Delay D reported by the controller
    commands_rejected: int  #: commands refused by set_command (non-finite or wrong shape)
    guard: GuardCounters  #: how often the guard changed commands, summed over sessions
    lockstep_timeouts: int = 0  #: lock-step datagrams answered without a timely command


class RsiDriver:
    """UDP RSI server. ``start()`` binds and starts the thread; ``close()`` stops cleanly.

    The driver is an external resource of the Drake diagram (like a socket or a camera): its
    thread must keep answering the controller even while the Simulator is between steps, so it
    cannot live in a Drake context. Systems that use it hold only the handle.
    """

    def __init__(
        self,
        config: RsiDriverConfig | None = None,
        on_event: Callable[[str, str], None] | None = None,
    ) -> None:
        self.config = config or RsiDriverConfig()
        self._on_event = on_event
        self._lock = threading.Lock()
        #: signalled when a command arrives, a stop is requested or a datagram was answered
        self._cond = threading.Condition(self._lock)
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._closing = threading.Event()
        self._finished = threading.Event()
        self._command: np.ndarray | None = None
        self._t_command = -np.inf
        self._previous_command: np.ndarray | None = None
        self._t_previous_command = -np.inf
        self._t_offered = -np.inf  #: newest stamp passed to set_command, accepted or not
        self._estop = False
        self._guard: MotionGuard | None = None
        self._guard_totals = GuardCounters()
        self._connected = False
        self._session = 0
        self._k = -1  #: index of the last datagram answered in this session
        self._last_ipoc = -1
        self._t_last_rx = -np.inf  #: wall time the controller was last heard (reply in lock-step)
        self._q_measured = np.full(6, np.nan)
        self._q_setpoint = np.full(6, np.nan)
        self._v_estimated = np.zeros(6)
        self._t_measured = -np.inf
        self._delay = 0
        self._stop_sent = False
        self._t_stop_requested: float | None = None
        self._counts: Counter[str] = Counter()
        self._rejected: Counter[str] = Counter()
        self._max_delay = 0
        self._latency = np.zeros(self.config.latency_samples)
        self._latency_n = 0
        self._last_log = -np.inf
        self._mode_log: deque[tuple[float, str]] = deque(maxlen=4096)
        self._answered: deque[tuple[float, DriverState]] = deque(maxlen=ANSWERED_STATES)

    # ----------------------------------------------------------------------------- lifecycle
    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port); valid after :meth:`start`."""
        if self._sock is None:
            raise RuntimeError("driver not started")
        return self._sock.getsockname()

    def start(self) -> RsiDriver:
        """Bind the UDP port and start answering in a daemon thread."""
        if self._thread is not None:
            raise RuntimeError("driver already started")
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind((self.config.host, self.config.port))
        sock.settimeout(0.01)
        enable_rx_timestamps(sock)
        self._sock = sock
        self._thread = threading.Thread(target=self._run, name="rsi-driver", daemon=True)
        self._thread.start()
        return self

    def close(self, timeout_s: float | None = None) -> None:
        """Ramp the arm to rest, send Stop=1, then close the socket (blocks up to the stop
        timeout plus a margin). Safe to call twice and from a signal handler's caller. In
        lock-step the cycles the diagram has already fed are answered as usual first."""
        if self._thread is None:
            return
        with self._lock:
            if self._t_stop_requested is None:
                self._t_stop_requested = time.monotonic()
            self._closing.set()
            self._cond.notify_all()  # a lock-step wait for a command ends: ramp down now
        self._thread.join(timeout_s if timeout_s is not None else self.config.stop_timeout_s + 1.0)
        if self._sock is not None:
            self._sock.close()

    def __enter__(self) -> RsiDriver:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------------------- inputs
    def set_command(self, q_cmd: np.ndarray, t_command: float | None = None) -> bool:
        """Set the commanded joint position (rad, 6) stamped ``t_command`` (monotonic s, default
        now). A non-finite or misshaped command is refused, counted, and also withdraws the
        previous command so the watchdog ramps the arm down at once. Returns acceptance."""
        q = np.asarray(q_cmd, dtype=float).reshape(-1)
        ok = q.shape == (6,) and bool(np.all(np.isfinite(q)))
        with self._lock:
            t = time.monotonic() if t_command is None else float(t_command)
            # A refused command still counts as produced: a lock-step reply waits for the
            # diagram's commands, not for valid ones.
            self._t_offered = max(self._t_offered, t)
            self._cond.notify_all()
            if not ok:
                self._counts["commands_rejected"] += 1
                self._command = None
                self._previous_command = None
                return False
            if self._command is not None and t > self._t_command:
                self._previous_command = self._command
                self._t_previous_command = self._t_command
            elif self._command is None:
                self._previous_command = None
            self._command = q.copy()
            self._t_command = t
        return True

    def emergency_stop(self) -> None:
        """Latch the software e-stop: ramp to rest within the acceleration limits, then send
        Stop=1. The latch clears only with a new driver (a new RSI session needs a restart)."""
        with self._lock:
            if not self._estop:
                self._estop = True
                if self._t_stop_requested is None:
                    self._t_stop_requested = time.monotonic()
            self._cond.notify_all()
        self._event("estop", "software e-stop latched: ramping to rest, then Stop")

    # ------------------------------------------------------------------------------ outputs
    def state(self) -> DriverState:
        """A snapshot of the latest measured and sent state."""
        with self._lock:
            return self._state_locked()

    def wait_for_time(self, t: float, timeout_s: float = 10.0) -> DriverState:
        """Block until a datagram with (virtual) time >= ``t`` - 1e-9 s has been answered and
        return the state as that datagram was answered: the first such datagram among the last
        :data:`ANSWERED_STATES`, so a driver that has run a cycle ahead still gives the state of
        the cycle asked for. Raises TimeoutError after ``timeout_s`` (wall s)."""
        t_deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                found = None
                for t_k, snapshot in reversed(self._answered):
                    if t_k < t - TIME_TOLERANCE_S:
                        break
                    found = snapshot
                if found is not None:
                    return found
                remaining = t_deadline - time.monotonic()
                if remaining <= 0.0:
                    raise TimeoutError(f"RSI driver: no datagram at t >= {t:.6f} s answered")
                self._cond.wait(remaining)

    def _state_locked(self) -> DriverState:
        """The current state; the caller holds the lock."""
        g = self._guard
        return DriverState(
            connected=self._connected,
            session=self._session,
            mode=g.mode if (g is not None and self._connected) else "idle",
            ipoc=self._last_ipoc,
            t_measured=self._t_measured,
            q_measured=self._q_measured.copy(),
            q_setpoint=self._q_setpoint.copy(),
            v_estimated=self._v_estimated.copy(),
            q_start=(g.q_start.copy() if g is not None else np.full(6, np.nan)),
            q_sent=(g.q_out.copy() if g is not None else np.full(6, np.nan)),
            controller_delay=self._delay,
            estop=self._estop,
            stop_sent=self._stop_sent,
        )

    def stats(self) -> DriverStats:
        """Counters and latency percentiles since start."""
        with self._lock:
            n = min(self._latency_n, self._latency.size)
            lat = self._latency[:n] * 1000.0
            pct = np.percentile(lat, [50, 99]) if n else np.array([np.nan, np.nan])
            totals = GuardCounters(**self._guard_totals.__dict__)
            if self._guard is not None:
                for k, v in self._guard.counters.__dict__.items():
                    setattr(totals, k, getattr(totals, k) + v)
            return DriverStats(
                datagrams=self._counts["datagrams"],
                replies=self._counts["replies"],
                rejected=dict(self._rejected),
                stale_datagrams=self._counts["stale"],
                sessions=self._session,
                lost_events=self._counts["lost"],
                late_replies=self._counts["late"],
                latency_ms_p50=float(pct[0]),
                latency_ms_p99=float(pct[1]),
                latency_ms_max=float(lat.max()) if n else float("nan"),
                max_controller_delay=self._max_delay,
                commands_rejected=self._counts["commands_rejected"],
                guard=totals,
                lockstep_timeouts=self._counts["lockstep_timeouts"],
            )

    def mode_changes(self) -> list[tuple[float, str]]:
        """Recent guard mode changes as (receive time on ``time.monotonic`` s, or the virtual
        time in lock-step; new mode), oldest first (up to 4096): when the watchdog ramped, when
        tracking resumed."""
        with self._lock:
            return list(self._mode_log)

    def latencies_ms(self) -> np.ndarray:
        """The recorded reply latencies (ms), oldest first (up to ``latency_samples``)."""
        with self._lock:
            n = self._latency_n
            cap = self._latency.size
            if n <= cap:
                return self._latency[:n] * 1000.0
            i = n % cap
            return np.concatenate([self._latency[i:], self._latency[:i]]) * 1000.0

    # ----------------------------------------------------------------------------- the loop
    def _event(self, kind: str, message: str) -> None:
        LOGGER.warning("RSI %s: %s", kind, message)
        if self._on_event is not None:
            self._on_event(kind, message)

    def _set_priority(self) -> None:
        prio = self.config.realtime_priority
        if prio is None:
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        except (OSError, AttributeError) as err:
            LOGGER.warning("RSI driver: could not set SCHED_FIFO %d (%s)", prio, err)

    def _run(self) -> None:
        self._set_priority()
        sock = self._sock
        assert sock is not None
        try:
            while True:
                try:
                    data, addr, t_rx = recv_timestamped(sock, 2048)
                except (TimeoutError, InterruptedError):
                    if self._check_lost_and_finished(time.monotonic()):
                        return
                    continue
                except OSError:
                    return
                if self._handle(sock, data, addr, t_rx):
                    return
                if self._check_lost_and_finished(time.monotonic()):
                    return
        finally:
            self._finished.set()

    def _check_lost_and_finished(self, now: float) -> bool:
        """Report a lost controller; True when the loop should end."""
        cfg = self.config
        # A lock-step controller may pause as long as it likes (it is not real time): only a
        # silence as long as its own timeout means it is gone.
        lost_s = cfg.lost_controller_s
        if cfg.lockstep:
            lost_s = max(lost_s, cfg.lockstep_timeout_s)
        with self._lock:
            lost = self._connected and now - self._t_last_rx > lost_s
            if lost:
                self._connected = False
                self._counts["lost"] += 1
            closing = self._closing.is_set()
            done = closing and (not self._connected or self._stop_sent)
            if closing and self._t_stop_requested is not None:
                waited = now - self._t_stop_requested
                done = done or waited > self.config.stop_timeout_s + 0.5
        if lost:
            self._event("lost", f"no datagram for {lost_s * 1000:.0f} ms")
        return done

    def _reject(self, reason: str, message: str, t: float) -> None:
        self._rejected[reason] += 1
        if t - self._last_log > 1.0:
            self._last_log = t
            LOGGER.warning("RSI datagram refused (%s): %s", reason, message)

    def _handle(self, sock: socket.socket, data: bytes, addr: tuple[str, int], t_rx: float) -> bool:
        """Answer one datagram received at ``t_rx`` (kernel stamp, monotonic s). True when the
        loop should end (Stop sent on shutdown)."""
        cfg = self.config
        with self._lock:
            self._counts["datagrams"] += 1
            if cfg.controller_host is not None and addr[0] != cfg.controller_host:
                self._reject("foreign_source", f"datagram from {addr[0]}", t_rx)
                return False
            try:
                msg = parse_rob(data)
            except RsiMessageError as err:
                self._reject(err.reason, str(err), t_rx)
                return False
            new_session = self._is_new_session(msg, t_rx)
            if not new_session and msg.ipoc <= self._last_ipoc:
                self._counts["stale"] += 1
                return False
            k = 0 if new_session else self._k + 1
            # t: the datagram's time on the driver's clock; t_wall: when the controller was last
            # heard, on the wall clock (in lock-step the end of our wait: it waited for us).
            t, t_wall = t_rx, t_rx
            fed = False  # lock-step: the diagram has produced the command this cycle needs
            if cfg.lockstep:
                t = k * cfg.guard.cycle_s
                fed = self._await_command(t)
                t_wall = time.monotonic()
            if new_session:
                self._start_session(msg.q_setpoint)
            else:
                self._estimate_velocity(msg.q_actual, t)
            guard = self._guard
            assert guard is not None
            self._k = k
            self._connected = True
            self._t_last_rx = t_wall
            self._last_ipoc = msg.ipoc
            self._q_measured = msg.q_actual
            self._q_setpoint = msg.q_setpoint
            self._t_measured = t
            self._delay = msg.delay
            self._max_delay = max(self._max_delay, msg.delay)
            # In lock-step close() lets every cycle the diagram has fed be answered as usual,
            # so where a run ends does not depend on when close() came; the e-stop acts at once.
            stopping = self._estop or (self._closing.is_set() and not fed)
            fresh = (
                self._command is not None
                and t - self._t_command <= cfg.guard.stale_command_s
                and not stopping
            )
            if msg.delay > 0 and not new_session:
                guard.resync(msg.q_setpoint)
            mode_before = guard.mode
            guard.step(self._interpolated_command(t), usable=fresh)
            if guard.mode != mode_before or new_session:
                self._mode_log.append((t, guard.mode))
            stop = None
            if stopping:
                t_req = self._t_stop_requested if self._t_stop_requested is not None else t_wall
                at_rest = guard.mode == HOLDING
                if at_rest or t_wall - t_req > cfg.stop_timeout_s:
                    stop = True
            reply = build_sen(
                SenMessage(
                    ipoc=msg.ipoc, correction=guard.correction, stop=stop, sen_type=cfg.sen_type
                )
            )
        try:
            sock.sendto(reply, addr)
        except OSError as err:
            self._reject("send_failed", str(err), t_wall)
            return False
        latency = time.monotonic() - t_wall
        with self._lock:
            self._counts["replies"] += 1
            self._latency[self._latency_n % self._latency.size] = latency
            self._latency_n += 1
            late_s = cfg.late_reply_s if cfg.late_reply_s is not None else cfg.guard.cycle_s
            if latency > late_s:
                self._counts["late"] += 1
            if stop:
                self._stop_sent = True
            self._answered.append((t, self._state_locked()))
            self._cond.notify_all()
        if stop:
            self._event("stop", "Stop=1 sent: RSI ends on the controller")
            return self._closing.is_set() or self._estop
        return False

    def _await_command(self, t: float) -> bool:
        """Lock-step: wait (the lock held, released while waiting) until the diagram has
        produced a command stamped at or after ``t - command_delay_s`` (s, virtual), a stop is
        requested, or ``lockstep_timeout_s`` passes (then the reply is computed as without
        lock-step, from a command that is stale by then, and the watchdog ramps). True when
        that command is there."""
        cfg = self.config
        t_needed = t - cfg.command_delay_s - TIME_TOLERANCE_S
        self._cond.wait_for(
            lambda: self._t_offered >= t_needed or self._estop or self._closing.is_set(),
            cfg.lockstep_timeout_s,
        )
        fed = self._t_offered >= t_needed
        if not (fed or self._estop or self._closing.is_set()):
            self._counts["lockstep_timeouts"] += 1
            LOGGER.warning(
                "RSI lock-step: no command for t = %.3f s within %.1f s", t, cfg.lockstep_timeout_s
            )
        return fed

    def _is_new_session(self, msg: RobMessage, t_rx: float) -> bool:
        """Whether ``msg`` starts a new RSI session (a new start pose for the corrections).

        In absolute mode a wrong answer commands a jump, so the rule is conservative: after a
        silence the old session goes on when the controller still holds the set point we last saw
        (ASPos within the steps it may have applied since) and either reports the cycles it
        waited (Delay > 0) or the silence was shorter than ``session_gap_s`` (a restart of RSI on
        the controller runs a KRL program and takes longer). Anything else is a new session.
        """
        if self._guard is None:
            return True
        if msg.ipoc + 1_000_000 < self._last_ipoc:  # IPOC jumped far backwards
            return True
        if self._connected:
            return False
        tol = 2.0 * float(np.max(self._guard.step_max)) + 1e-4
        same_pose = bool(np.all(np.abs(msg.q_setpoint - self._q_setpoint) <= tol))
        short_gap = t_rx - self._t_last_rx <= self.config.session_gap_s
        return not (same_pose and (msg.delay > 0 or short_gap))

    def _interpolated_command(self, t: float) -> np.ndarray | None:
        """The command at ``t - command_delay_s`` (rad), linear between the two newest samples and
        held at the ends (never extrapolated). A time within :data:`TIME_TOLERANCE_S` of a sample
        gives that sample exactly, so float rounding of (virtual) times cannot change a reply."""
        q1, t1 = self._command, self._t_command
        q0, t0 = self._previous_command, self._t_previous_command
        if q1 is None or q0 is None or t1 <= t0:
            return q1
        t_eval = t - self.config.command_delay_s
        if t_eval >= t1 - TIME_TOLERANCE_S:
            return q1
        if t_eval <= t0 + TIME_TOLERANCE_S:
            return q0
        s = (t_eval - t0) / (t1 - t0)
        return q0 + s * (q1 - q0)

    def _start_session(self, q_setpoint: np.ndarray) -> None:
        if self._guard is not None:
            for k, v in self._guard.counters.__dict__.items():
                setattr(self._guard_totals, k, getattr(self._guard_totals, k) + v)
        self._guard = MotionGuard(self.config.guard, q_setpoint)
        self._session += 1
        self._stop_sent = False
        self._answered.clear()  # the virtual clock restarts at 0
        self._v_estimated = np.zeros(6)
        self._counts["sessions"] += 1
        if self._session > 1:
            LOGGER.warning("RSI session %d started (controller restarted RSI)", self._session)

    def _estimate_velocity(self, q_actual: np.ndarray, t: float) -> None:
        cycle = self.config.guard.cycle_s
        cycles = max(1, round((t - self._t_measured) / cycle))
        self._v_estimated = (q_actual - self._q_measured) / (cycles * cycle)
