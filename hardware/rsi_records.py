"""The RSI driver's settings and what it reports: its state, its statistics, and its fault
dumps on disk.

Kept apart from :mod:`ttdrake.hardware.rsi_driver` so that the driver module holds the reply loop
only; the dataclasses are re-exported there.
"""

from __future__ import annotations

import ctypes
import json
import logging
import os
import queue
import threading
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ttdrake.hardware.rsi_guard import GuardConfig, GuardCounters
from ttdrake.hardware.rsi_link import FaultDump

LOGGER = logging.getLogger(__name__)
#: How many fault dumps the driver keeps in memory.
FAULT_DUMPS_KEPT = 16


@dataclass
class RsiDriverConfig:
    """Settings of the PC side of RSI (SI units)."""

    host: str = "0.0.0.0"  #: address to bind; the PC's address on the RSI network in production
    port: int = 49152  #: UDP port; must match the controller's RSI Ethernet configuration
    controller_host: str | None = None  #: accept datagrams only from this address (None: any)
    sen_type: str = "ImFree"  #: Type attribute of <Sen>; must match the controller's config
    guard: GuardConfig = field(default_factory=GuardConfig)  #: PC-side limits and watchdog
    #: the controller counts as lost after this many cycles without a datagram answered: its
    #: own timeout (the ETHERNET object's), so it has ended RSI by then; only then may a new
    #: connection start
    lost_after_cycles: int = 100
    #: an IPOC may advance by at most (cycles elapsed + this) increments per datagram
    ipoc_slack_cycles: int = 10
    #: the command is evaluated this long in the past, interpolating linearly between the two
    #: newest command samples by their timestamps (s); one command period removes the aliasing
    #: between the diagram's update times and the controller's cycle
    command_delay_s: float = 0.004
    stop_timeout_s: float = 3.0  #: longest ramp before Stop=1 is sent on shutdown (s)
    late_reply_s: float | None = None  #: reply latency counted as late (s); None: one cycle
    latency_samples: int = 1 << 18  #: how many recent latencies to keep for percentiles
    realtime_priority: int | None = None  #: SCHED_FIFO priority for the thread (needs rights)
    lock_memory: bool = False  #: mlockall(current and future pages) at start (needs rights)
    freeze_gc: bool = False  #: gc.freeze() at start: later collections skip what exists now
    ring_size: int = 64  #: datagrams (and replies) kept for the fault dumps
    fault_log_dir: str | None = None  #: where fault dumps are written (None: memory only)
    #: lock-step: virtual clock t = n * guard.cycle_s; answer a datagram once a command stamped
    #: >= t - command_delay_s is held (see the module docstring)
    lockstep: bool = False
    lockstep_timeout_s: float = 10.0  #: lock-step: longest wait for that command (s)


@dataclass(frozen=True)
class DriverState:
    """A consistent snapshot of what the driver knows. Times: monotonic s (the virtual clock in
    lock-step); angles: rad."""

    connected: bool  #: a controller is sending datagrams
    session: int  #: connections (RSI sessions) seen so far
    mode: str  #: the guard's mode: tracking, resuming, ramping, holding, or "idle"
    ipoc: int  #: IPOC of the last datagram answered
    t_measured: float  #: the cycle time of that datagram (its virtual time in lock-step)
    q_measured: np.ndarray  #: AIPos, actual axis angles
    q_setpoint: np.ndarray  #: ASPos, the controller's axis set point (NaN when not sent)
    v_estimated: np.ndarray  #: joint velocity from successive AIPos (rad/s)
    q_start: np.ndarray  #: the connection's origin (ASPos, else AIPos, of its first datagram)
    q_sent: np.ndarray  #: last commanded absolute joint position sent
    controller_delay: int  #: Delay D of the last datagram
    estop: bool  #: the e-stop input is latched
    stop_sent: bool  #: Stop=1 has been sent in this session


@dataclass(frozen=True)
class DriverStats:
    """Counters and timing of the driver since it started."""

    datagrams: int  #: datagrams received
    replies: int  #: replies sent (repeats included)
    rejected: dict[str, int]  #: datagrams not answered, by cause
    stale_datagrams: int  #: datagrams with an IPOC older than the last answered (in rejected)
    sessions: int  #: connections
    lost_events: int  #: times the controller was lost
    late_replies: int  #: replies slower than late_reply_s
    latency_ms_p50: float  #: reply latency, median (ms)
    latency_ms_p99: float  #: reply latency, 99th percentile (ms)
    latency_ms_max: float  #: reply latency, worst (ms)
    max_controller_delay: int  #: largest Delay D reported by the controller
    commands_rejected: int  #: commands refused by set_command (non-finite or wrong shape)
    guard: GuardCounters  #: how often the guard changed commands, summed over sessions
    lockstep_timeouts: int = 0  #: lock-step datagrams answered without a timely command
    repeated_ipoc: int = 0  #: re-sent IPOCs answered again with the same reply
    missed_replies: int = 0  #: cycles after which the controller had gone without a reply
    cycle_measured_ms: float = float("nan")  #: the controller's cycle, measured (ms)
    cpu_us_per_reply_p50: float = float("nan")  #: thread CPU time per reply, median (us)
    fault_dumps: int = 0  #: fault dumps taken (more were suppressed by the rate limit)


def write_fault_dump(path: Path, dump: FaultDump) -> Path:
    """Write ``dump`` to ``path`` as JSON lines, one per datagram, oldest first: receive time
    (monotonic s), source [host, port] (["reply", IPOC] for the driver's own replies), verdict
    and the datagram as ASCII (other bytes escaped). Returns ``path``."""
    with path.open("w") as f:
        for t, source, data, verdict in dump.datagrams:
            line = {"t": t, "source": list(source), "verdict": verdict}
            line["datagram"] = data.decode("ascii", "backslashreplace")
            f.write(json.dumps(line) + "\n")
    return path


class ReplyTiming:
    """The last ``n`` replies' latency (s) and thread CPU time (s), in preallocated rings."""

    def __init__(self, n: int) -> None:
        self._latency = np.zeros(n)
        self._cpu = np.zeros(n)
        self._count = 0

    def record(self, latency_s: float, cpu_s: float) -> None:
        i = self._count % self._latency.size
        self._latency[i] = latency_s
        self._cpu[i] = cpu_s
        self._count += 1

    def latencies_ms(self) -> np.ndarray:
        """Oldest first (ms)."""
        return self._ordered(self._latency) * 1000.0

    def cpu_us(self) -> np.ndarray:
        """Oldest first (us)."""
        return self._ordered(self._cpu) * 1e6

    def _ordered(self, ring: np.ndarray) -> np.ndarray:
        n, cap = self._count, ring.size
        if n <= cap:
            return ring[:n].copy()
        return np.concatenate([ring[n % cap :], ring[: n % cap]])


class FaultLog:
    """The driver's fault dumps: the last :data:`FAULT_DUMPS_KEPT` in memory and, with a
    folder, each written by a thread of its own as ``rsi-fault-<n>-<cause>.jsonl`` (the reply
    loop only queues it). :meth:`take` is the link's ``on_dump``."""

    def __init__(self, folder: str | None) -> None:
        self.folder = None if folder is None else Path(folder)
        self.count = 0  #: dumps taken
        self._kept: deque[FaultDump] = deque(maxlen=FAULT_DUMPS_KEPT)
        self._queue: queue.SimpleQueue[FaultDump | None] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        if self.folder is not None and self._thread is None:
            self._thread = threading.Thread(target=self._write, name="rsi-faults", daemon=True)
            self._thread.start()

    def take(self, dump: FaultDump) -> None:
        self._kept.append(dump)
        self.count += 1
        if self.folder is not None:
            self._queue.put(dump)

    def dumps(self) -> list[FaultDump]:
        return list(self._kept)

    def close(self, timeout_s: float = 2.0) -> None:
        """Write what is queued, then stop the writer."""
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join(timeout_s)
            self._thread = None

    def _write(self) -> None:
        assert self.folder is not None
        self.folder.mkdir(parents=True, exist_ok=True)
        seq = 0
        while (dump := self._queue.get()) is not None:
            seq += 1
            path = write_fault_dump(self.folder / f"rsi-fault-{seq:05d}-{dump.cause}.jsonl", dump)
            LOGGER.warning("RSI fault (%s): last datagrams written to %s", dump.cause, path)


def lock_memory() -> None:
    """mlockall(MCL_CURRENT | MCL_FUTURE): no page of this process is swapped out or faulted
    in lazily later. Needs CAP_IPC_LOCK or a large enough RLIMIT_MEMLOCK; a warning otherwise."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        if libc.mlockall(1 | 2) != 0:
            raise OSError(ctypes.get_errno(), os.strerror(ctypes.get_errno()))
    except OSError as err:
        LOGGER.warning("RSI driver: mlockall failed (%s)", err)
