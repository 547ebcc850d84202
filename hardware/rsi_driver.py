"""The KUKA RSI driver: a UDP server in its own thread that answers every controller cycle.

The controller sends one ``<Rob>`` every cycle (4 ms, or 12 ms in the IPO mode) and expects the
``<Sen>`` reply within it; a run of late cycles ends RSI (FACTS.md, "KUKA RSI"). So the driver
runs in a thread of its own that only waits on the socket: the diagram hands it commands with
:meth:`RsiDriver.set_command` and reads :meth:`RsiDriver.state`.

Each datagram goes through :class:`~ttdrake.hardware.rsi_link.RsiLink` first: strict parsing
(:mod:`ttdrake.hardware.rsi_messages`), the source lock (after lock-on only the locked address
and port are answered), the IPOC rules (older: ignored; the one answered last: the same reply
again; further ahead than the clock allows: refused) and the lost-controller rule; a refused
datagram gets no reply (the controller holds the last correction) and its cause is counted. Then

1. the first datagram of a connection sets its origin: ASPos, or AIPos where the configuration
   sends no ASPos. Corrections are absolute (``AK = q_out - origin``) and the first is 0: the
   first command is the measured pose;
2. when the controller went without a reply since the last one it got (its Delay counter rose,
   whatever its counting rule, or IPOCs are missing), the guard restarts, at rest, from the
   position the controller holds: the origin plus the last correction the driver knows it
   applied (its own record; ASPos is not trusted after lock-on);
3. :class:`~ttdrake.hardware.rsi_guard.MotionGuard` shapes the command (joint limits, correction
   window, workspace fence, speed override, speed and acceleration limits for the measured
   cycle, watchdog ramp-down);
4. the reply carries ``AK``, with ``Stop=1`` once a requested stop (shutdown, Ctrl-C, e-stop
   input) has ramped the arm to rest, and echoes IPOC.

The driver needs ``AIPos`` and ``IPOC`` in the ``<Rob>``; ``ASPos`` (the origin) and ``Delay``
(missed replies) are used where present. Timing statistics (reply latency from the kernel receive
stamp to the send, its CPU time, late replies, the controller's Delay, the measured cycle) are
kept for :meth:`RsiDriver.stats`; the last datagrams are written out on any fault
(``fault_log_dir``; :meth:`RsiDriver.fault_dumps`). All timestamps are ``time.monotonic``
seconds (but see lock-step); all angles are radians.

Lock-step (``RsiDriverConfig.lockstep``, with a lock-step controller such as the emulator's): the
driver's clock is virtual. A datagram ``n`` controller cycles after lock-on has the time
``t = n * guard.cycle_s``, used wherever the cycle time is used otherwise (command staleness and
interpolation, the stamps of the state), and it is answered only once the driver holds a command
stamped at or after ``t - command_delay_s`` (it waits up to ``lockstep_timeout_s``, then answers
as it would otherwise, so the watchdog ramps). A diagram whose context time is that virtual time
(:class:`~ttdrake.hardware.rsi_system.RsiArmSystem` sets the clock offset to 0) thus gets replies
computed from exactly the commands it has produced, whatever the scheduling of the threads, and
:meth:`RsiDriver.wait_for_time` gives it the state of a given cycle. Wall-clock rules stay on the
wall clock: the lost-controller silence (at least ``lockstep_timeout_s`` in lock-step, measured
from the reply, since the controller waits for us) and the stop timeout; the reply latency is
measured from the end of the wait. ``close()`` answers the cycles the diagram has fed before it
ramps down, so a lock-step run ends at the same cycle whenever ``close()`` comes.

:meth:`RsiDriver.handle_datagram` is the whole per-datagram rule without the socket: the thread
calls it with the kernel receive stamp, tests call it with made-up ones.

The e-stop input is a software stop (ramp to rest, then end RSI), not a safety function: the
robot's safety circuit (the pendant's and the cell's e-stop buttons) must stay wired.
"""

from __future__ import annotations

import gc
import logging
import os
import socket
import threading
import time
from collections import Counter, deque
from collections.abc import Callable

import numpy as np

from ttdrake.hardware.rsi_guard import HOLDING, GuardCounters, MotionGuard
from ttdrake.hardware.rsi_link import DROP, NEW, REPEAT, Admission, FaultDump, RsiLink
from ttdrake.hardware.rsi_messages import SenMessage, build_sen
from ttdrake.hardware.rsi_records import (  # noqa: F401 (RsiDriverConfig: re-exported)
    DriverState,
    DriverStats,
    FaultLog,
    ReplyTiming,
    RsiDriverConfig,
    lock_memory,
)
from ttdrake.hardware.udp import enable_rx_timestamps, recv_timestamped

LOGGER = logging.getLogger(__name__)


#: Two times closer than this (s) are the same instant: virtual times n * cycle_s and the
#: diagram's context times may differ by float rounding.
TIME_TOLERANCE_S = 1e-9
#: How many answered datagrams' states :meth:`RsiDriver.wait_for_time` can look back on.
ANSWERED_STATES = 64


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
        cfg = self.config
        self._on_event = on_event
        self._lock = threading.Lock()
        #: signalled when a command arrives, a stop is requested or a datagram was answered
        self._cond = threading.Condition(self._lock)
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._fault_log = FaultLog(cfg.fault_log_dir)
        self._closing = threading.Event()
        self._command: np.ndarray | None = None
        self._t_command = -np.inf
        self._previous_command: np.ndarray | None = None
        self._t_previous_command = -np.inf
        self._t_offered = -np.inf  #: newest stamp passed to set_command, accepted or not
        self._estop = False
        self._guard: MotionGuard | None = None
        self._guard_totals = GuardCounters()
        self._link = RsiLink(
            cycle_s=cfg.guard.cycle_s,
            lost_after_cycles=cfg.lost_after_cycles,
            lockstep=cfg.lockstep,
            lockstep_timeout_s=cfg.lockstep_timeout_s,
            controller_host=cfg.controller_host,
            ipoc_slack_cycles=cfg.ipoc_slack_cycles,
            ring_size=cfg.ring_size,
            on_dump=self._fault_log.take,
        )
        self._held = np.zeros(6)  #: the correction the controller holds, by our record (rad)
        self._sent = np.zeros(6)  #: the correction of the last reply (rad)
        self._q_measured = np.full(6, np.nan)
        self._q_received = np.full(6, np.nan)  #: AIPos of the newest datagram admitted
        self._q_setpoint = np.full(6, np.nan)
        self._v_estimated = np.zeros(6)
        self._t_measured = -np.inf
        self._delay = 0
        self._stop_sent = False
        self._t_stop_requested: float | None = None
        self._t_reply_ref = 0.0  #: lock-step: when the reply's command wait ended
        self._stop_pending = False  #: a Stop=1 reply is on its way: report it once sent
        #: (cycle time, previous AIPos or None, its time) of the cycle answered last, until its
        #: bookkeeping is done after the send
        self._post: tuple[float, np.ndarray | None, float] | None = None
        self._counts: Counter[str] = Counter()
        self._max_delay = 0
        self._timing = ReplyTiming(cfg.latency_samples)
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
        if self.config.lock_memory:
            lock_memory()
        if self.config.freeze_gc:
            gc.freeze()
        self._fault_log.start()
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
        self._fault_log.close()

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

    def received_pose(self) -> np.ndarray:
        """AIPos (rad) of the newest datagram admitted, answered or not (NaN before the first):
        in lock-step the first reply waits for the diagram's first command, and a session's
        preamble checks the arm's pose before it builds the diagram."""
        with self._lock:
            return self._q_received.copy()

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
        connected = self._link.connected
        return DriverState(
            connected=connected,
            session=self._link.connections,
            mode=g.mode if (g is not None and connected) else "idle",
            ipoc=self._link.last_ipoc,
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
            lat = self._timing.latencies_ms()
            pct = np.percentile(lat, [50, 99]) if lat.size else np.array([np.nan, np.nan])
            cpu = self._timing.cpu_us()
            totals = GuardCounters(**self._guard_totals.__dict__)
            if self._guard is not None:
                for k, v in self._guard.counters.__dict__.items():
                    setattr(totals, k, getattr(totals, k) + v)
            link = self._link.counts
            events = ("lost", "repeated_ipoc", "missed_replies", "dumps_suppressed")
            cycle = self._link.cycle_measured_s
            return DriverStats(
                datagrams=self._counts["datagrams"],
                replies=self._counts["replies"],
                rejected={k: v for k, v in link.items() if k not in events},
                stale_datagrams=link["stale_ipoc"],
                sessions=self._link.connections,
                lost_events=link["lost"],
                late_replies=self._counts["late"],
                latency_ms_p50=float(pct[0]),
                latency_ms_p99=float(pct[1]),
                latency_ms_max=float(lat.max()) if lat.size else float("nan"),
                max_controller_delay=self._max_delay,
                commands_rejected=self._counts["commands_rejected"],
                guard=totals,
                lockstep_timeouts=self._counts["lockstep_timeouts"],
                repeated_ipoc=link["repeated_ipoc"],
                missed_replies=link["missed_replies"],
                cycle_measured_ms=float("nan") if cycle is None else cycle * 1000.0,
                cpu_us_per_reply_p50=float(np.median(cpu)) if cpu.size else float("nan"),
                fault_dumps=self._fault_log.count,
            )

    def mode_changes(self) -> list[tuple[float, str]]:
        """Recent guard mode changes as (cycle time on ``time.monotonic`` s, or the virtual time
        in lock-step; new mode), oldest first (up to 4096): when the watchdog ramped, when
        tracking resumed."""
        with self._lock:
            return list(self._mode_log)

    def latencies_ms(self) -> np.ndarray:
        """The recorded reply latencies (ms), oldest first (up to ``latency_samples``)."""
        with self._lock:
            return self._timing.latencies_ms()

    def cpu_us_per_reply(self) -> np.ndarray:
        """The recorded thread CPU times per reply (us), oldest first."""
        with self._lock:
            return self._timing.cpu_us()

    def fault_dumps(self) -> list[FaultDump]:
        """The last fault dumps (up to 16), oldest first."""
        with self._lock:
            return self._fault_log.dumps()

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
        while True:
            try:
                data, addr, t_rx = recv_timestamped(sock, 2048)
            except (TimeoutError, InterruptedError):
                if self._check_lost_and_finished(time.monotonic(), quiet=True):
                    return
                continue
            except OSError:
                return
            cpu0 = time.thread_time()
            reply = self._reply_for(data, addr, t_rx)
            if reply is not None:
                self._send(sock, reply, addr, t_rx, cpu0)
            self._after_reply()  # the bookkeeping that the reply need not wait for
            if self._check_lost_and_finished(time.monotonic(), quiet=False):
                return

    def _check_lost_and_finished(self, now: float, quiet: bool) -> bool:
        """Report a lost controller (only on a quiet socket: after a stall of this thread the
        queued datagrams' stamps, not ``now``, tell whether the controller went silent); True
        when the loop should end."""
        with self._lock:
            lost = quiet and self._link.check_lost(now)
            closing = self._closing.is_set()
            done = closing and (not self._link.connected or self._stop_sent)
            if closing and self._t_stop_requested is not None:
                waited = now - self._t_stop_requested
                done = done or waited > self.config.stop_timeout_s + 0.5
        if lost:
            self._event("lost", f"no datagram for {self._link.lost_after_s() * 1000:.0f} ms")
        return done

    def _send(
        self, sock: socket.socket, reply: bytes, addr: tuple[str, int], t_rx: float, cpu0: float
    ) -> None:
        try:
            sock.sendto(reply, addr)
        except OSError as err:
            with self._lock:
                self._counts["send_failed"] += 1
            LOGGER.warning("RSI reply not sent: %s", err)
            return
        t_sent = time.monotonic()
        cpu = time.thread_time() - cpu0
        with self._lock:
            # Latency from the kernel stamp (in lock-step from the end of the command wait).
            t_ref = self._t_reply_ref if self.config.lockstep else t_rx
            latency = t_sent - t_ref
            self._timing.record(latency, cpu)
            self._counts["replies"] += 1
            late_s = self.config.late_reply_s
            if latency > (late_s if late_s is not None else self.config.guard.cycle_s):
                self._counts["late"] += 1
        if self._stop_pending:
            self._stop_pending = False
            self._event("stop", "Stop=1 sent: RSI ends on the controller")

    def handle_datagram(self, data: bytes, addr: tuple[str, int], t_rx: float) -> bytes | None:
        """The reply to one datagram received at ``t_rx`` (kernel stamp, monotonic s), or None
        when it gets none. Updates the state as if the reply had been sent (the thread sends
        it). In lock-step it may wait for the diagram's command (see the module docstring)."""
        reply = self._reply_for(data, addr, t_rx)
        self._after_reply()
        return reply

    def _after_reply(self) -> None:
        """After the reply is out: the velocity estimate and the state snapshot of the cycle
        answered (what :meth:`wait_for_time` waits for)."""
        with self._lock:
            post, self._post = self._post, None
            if post is None:
                return
            t, q_previous, t_previous = post
            elapsed = t - t_previous
            if q_previous is not None and elapsed > TIME_TOLERANCE_S:
                self._v_estimated = (self._q_measured - q_previous) / elapsed
            self._answered.append((t, self._state_locked()))
            self._cond.notify_all()

    def _reply_for(self, data: bytes, addr: tuple[str, int], t_rx: float) -> bytes | None:
        """The reply (lock taken here); the bookkeeping is left to :meth:`_after_reply`."""
        with self._lock:
            lost_before = self._link.counts["lost"]
            self._counts["datagrams"] += 1
            t_wall = time.monotonic()
            adm = self._link.admit(data, addr, t_rx, t_wall)
            lost = self._link.counts["lost"] > lost_before
            if adm.kind == DROP:
                reply = None
            elif adm.kind == REPEAT:
                reply = adm.reply
                self._t_reply_ref = t_wall
            else:
                reply = self._answer_locked(adm, t_wall)
        if lost:
            self._event("lost", "the controller was silent; a new connection starts")
        return reply

    def _answer_locked(self, adm: Admission, t_wall: float) -> bytes:
        """Shape and build the reply for an admitted NEW or CYCLE datagram (lock held)."""
        cfg = self.config
        msg = adm.msg
        t = adm.t
        fed = False  # lock-step: the diagram has produced the command this cycle needs
        self._q_received = np.array(msg.q_actual, dtype=float)
        if cfg.lockstep:
            fed = self._await_command(t)
            t_wall = time.monotonic()
        self._t_reply_ref = t_wall
        new = adm.kind == NEW
        if new:
            origin = msg.q_setpoint if msg.q_setpoint is not None else msg.q_actual
            self._start_session(origin)
        self._post = (t, None if new else self._q_measured, self._t_measured)
        guard = self._guard
        assert guard is not None
        if not new:
            if adm.applied:
                self._held = self._sent
            if adm.held:  # it held the last correction it applied: restart from there, at rest
                guard.resync(guard.q_start + self._held)
        self._q_measured = msg.q_actual
        self._q_setpoint = msg.q_setpoint if msg.q_setpoint is not None else np.full(6, np.nan)
        self._t_measured = t
        self._delay = msg.delay
        self._max_delay = max(self._max_delay, msg.delay)
        # In lock-step close() lets every cycle the diagram has fed be answered as usual, so
        # where a run ends does not depend on when close() came; the e-stop acts at once.
        stopping = self._estop or (self._closing.is_set() and not fed)
        fresh = (
            self._command is not None
            and t - self._t_command <= cfg.guard.stale_command_s
            and not stopping
        )
        mode_before = guard.mode
        if not new or stopping:  # a connection's first reply commands its origin: AK = 0
            guard.step(self._interpolated_command(t), usable=fresh, dt=adm.dt)
        if guard.mode != mode_before or new:
            self._mode_log.append((t, guard.mode))
        stop = None
        if stopping:
            t_req = self._t_stop_requested if self._t_stop_requested is not None else t_wall
            if guard.mode == HOLDING or t_wall - t_req > cfg.stop_timeout_s:
                stop = True
        self._sent = guard.correction
        reply = build_sen(
            SenMessage(ipoc=msg.ipoc, correction=self._sent, stop=stop, sen_type=cfg.sen_type)
        )
        self._link.answered(reply, t_wall)
        if stop:
            self._stop_sent = True
            self._stop_pending = True
        return reply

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

    def _start_session(self, origin: np.ndarray) -> None:
        """A new connection: the guard starts at ``origin`` (rad) with zero correction."""
        if self._guard is not None:
            for k, v in self._guard.counters.__dict__.items():
                setattr(self._guard_totals, k, getattr(self._guard_totals, k) + v)
        self._guard = MotionGuard(self.config.guard, origin)
        self._held = np.zeros(6)
        self._sent = np.zeros(6)
        self._stop_sent = False
        self._answered.clear()  # the virtual clock restarts at 0
        self._v_estimated = np.zeros(6)
        if self._link.connections > 1:
            LOGGER.warning("RSI connection %d started", self._link.connections)


__all__ = ["ANSWERED_STATES", "DriverState", "DriverStats", "RsiDriver", "RsiDriverConfig"]
