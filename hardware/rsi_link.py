"""The RSI driver's link to its controller: which datagrams to answer, and on which clock.

:class:`RsiLink` is socket-free, so its rules can be tested datagram by datagram with made-up
receive times. For each datagram (bytes, source address, kernel receive time) it decides:

- **drop** (no reply; the cause is counted): refused by the strict parser (the parser's reason),
  from an address other than ``controller_host``, from any source other than the locked one
  (``foreign_source``), an IPOC older than the last one answered (``stale_ipoc``), or an IPOC that
  advanced further than the clock allows (``ipoc_jump``: more than the learned increment times
  the cycles elapsed on the kernel receive stamps plus ``ipoc_slack_cycles``);
- **repeat**: the IPOC answered last, again (a controller that re-sends after a missing reply,
  or a duplicate on the wire): the same reply is sent again, byte for byte, and nothing else
  changes (``repeated_ipoc``);
- **new**: the first datagram of a connection. Without a connection any source may lock on
  (within ``controller_host``); a connection ends only when it is really lost: no datagram
  answered for ``lost_after_cycles`` controller cycles (the controller's own timeout rule, so
  it has ended RSI by then), measured on the kernel stamps (or, in lock-step, on the wall clock
  from the last reply, as long as ``lockstep_timeout_s`` at least). The caller starts the
  connection's guard at the measured pose, so its first command moves nothing;
- **cycle**: answer it. ``applied`` says the controller applied the last reply; ``held`` that it
  went through at least one cycle without a reply since (it held the correction it had applied,
  and the guard must restart from there, at rest). Of the ``g`` cycles since the last datagram
  answered, ``g - 1`` certainly got no reply (their datagrams never came or were refused); the
  ``Delay`` counter tells whether the last reply was late too. Its rule is learned per
  connection: "consecutive" (late cycles in a row: it falls back to 0) once it falls, "cumulative"
  (all late cycles so far) once it keeps a non-zero value over a timely cycle; until then it is
  read as consecutive (the two agree while it has been 0).

The IPOC increment per cycle (1 on some controllers and simulators, the cycle in ms on others)
is learned at lock-on as the greatest common divisor of the advances seen (before it is known, an
advance of at most ``ipoc_max_increment`` per cycle is allowed).

The clock. Each answered datagram gets a time ``t`` and a cycle ``dt`` (the one the guard's
speed and acceleration limits apply to). In lock-step ``t = t_previous + cycle_s * cycles
advanced`` (0 at lock-on) and ``dt = cycle_s``. In real time :class:`~ttdrake.hardware.rsi_clock.
CycleClock` gives the time of the datagram's controller cycle (not its jittered receive stamp) and
the measured cycle, never more than ``cycle_s``.

Every datagram is kept in a ring of the last ``ring_size`` (receive time, source, bytes,
verdict); on a fault (a dropped datagram, a missed reply, a lost controller) the ring is handed
to ``on_dump`` (at most one dump per cause every ``dump_interval_s``; the others are counted).
"""

from __future__ import annotations

import math
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass

from ttdrake.hardware.rsi_clock import CycleClock
from ttdrake.hardware.rsi_messages import RobMessage, RsiMessageError, parse_rob

NEW = "new"
CYCLE = "cycle"
REPEAT = "repeat"
DROP = "drop"


@dataclass(frozen=True)
class Admission:
    """What to do with one datagram."""

    kind: str  #: NEW, CYCLE, REPEAT or DROP
    msg: RobMessage | None = None  #: the parsed datagram (NEW, CYCLE)
    t: float = 0.0  #: the cycle's time on the driver's clock (s; virtual in lock-step)
    dt: float = 0.0  #: the cycle the guard's limits apply to (s)
    applied: bool = True  #: CYCLE: the controller applied the last reply
    held: bool = False  #: CYCLE: the controller went through a cycle without a reply since
    reply: bytes | None = None  #: REPEAT: the reply to send again
    cause: str | None = None  #: DROP: why


@dataclass(frozen=True)
class FaultDump:
    """The last datagrams when a fault happened: (receive time s, source, bytes, verdict)."""

    cause: str
    t: float  #: receive time of the datagram that triggered it (monotonic s)
    datagrams: tuple[tuple[float, tuple[str, int], bytes, str], ...]


class RsiLink:
    """The connection state of the driver; see the module docstring. Not thread-safe: the
    driver calls it under its lock."""

    def __init__(
        self,
        cycle_s: float = 0.004,
        lost_after_cycles: int = 100,
        lockstep: bool = False,
        lockstep_timeout_s: float = 10.0,
        controller_host: str | None = None,
        ipoc_slack_cycles: int = 10,
        ipoc_max_increment: int = 12,
        ring_size: int = 64,
        dump_interval_s: float = 1.0,
        on_dump: Callable[[FaultDump], None] | None = None,
    ) -> None:
        if cycle_s <= 0.0 or lost_after_cycles < 1 or ipoc_slack_cycles < 1:
            raise ValueError("cycle_s > 0, lost_after_cycles >= 1, ipoc_slack_cycles >= 1")
        self.cycle_s = cycle_s
        self.lost_after_cycles = lost_after_cycles
        self.lockstep = lockstep
        self.lockstep_timeout_s = lockstep_timeout_s
        self.controller_host = controller_host
        self.ipoc_slack_cycles = ipoc_slack_cycles
        self.ipoc_max_increment = ipoc_max_increment
        self.dump_interval_s = dump_interval_s
        self.on_dump = on_dump
        self.counts: Counter[str] = Counter()  #: dropped datagrams by cause, repeats, events
        self.ring: deque[tuple[float, tuple[str, int], bytes, str]] = deque(maxlen=ring_size)
        self.connected = False
        self.address: tuple[str, int] | None = None  #: the locked source
        self.connections = 0
        self.increment: int | None = None  #: IPOC units per controller cycle, once learned
        self.last_ipoc = -1
        self._reply: bytes | None = None  #: the reply to last_ipoc
        self._t_last_rx = -math.inf  #: kernel stamp of the last datagram answered
        self._t_last_reply = -math.inf  #: wall time of the last reply (lock-step silence)
        self._t = 0.0  #: clock time of the last datagram answered
        self._delay: int | None = None
        self._delay_rule: str | None = None  #: "consecutive" or "cumulative", once learned
        self._clock = CycleClock(cycle_s)
        self._last_dump: dict[str, float] = {}

    # ------------------------------------------------------------------------------ queries
    @property
    def cycle_measured_s(self) -> float | None:
        """The controller's cycle measured on the receive stamps (s); None until measured (and
        always in lock-step)."""
        return self._clock.measured_cycle_s

    def lost_after_s(self) -> float:
        """The silence after which the connection is lost (s, on the driver's clocks)."""
        measured = self.cycle_measured_s or 0.0
        lost = self.lost_after_cycles * max(self.cycle_s, measured)
        return max(lost, self.lockstep_timeout_s) if self.lockstep else lost

    def dumps_suppressed(self) -> int:
        return self.counts["dumps_suppressed"]

    # ---------------------------------------------------------------------------- decisions
    def admit(self, data: bytes, addr: tuple[str, int], t_rx: float, t_wall: float) -> Admission:
        """Decide about one datagram received at ``t_rx`` (kernel stamp, monotonic s);
        ``t_wall`` is now (monotonic s)."""
        # Any arrival's kernel stamp is a safe clock for the silence of the locked source:
        # datagrams are handled in the order they arrived.
        if self.connected and self._silent(t_rx, t_wall):
            self._lose(t_rx)
        if self.controller_host is not None and addr[0] != self.controller_host:
            return self._drop("foreign_source", data, addr, t_rx)
        try:
            msg = parse_rob(data, poses=False)
        except RsiMessageError as err:
            return self._drop(err.reason, data, addr, t_rx)
        if not self.connected:
            return self._lock_on(msg, data, addr, t_rx)
        if addr != self.address:
            return self._drop("foreign_source", data, addr, t_rx)
        advance = msg.ipoc - self.last_ipoc
        if advance == 0:
            if self._reply is None:
                return self._drop("repeat_unanswered", data, addr, t_rx)
            self.counts["repeated_ipoc"] += 1
            self.ring.append((t_rx, addr, data, "repeated_ipoc"))
            return Admission(REPEAT, msg, reply=self._reply)
        if advance < 0:
            return self._drop("stale_ipoc", data, addr, t_rx)
        if advance > self._advance_bound(t_rx):
            return self._drop("ipoc_jump", data, addr, t_rx)
        return self._cycle(msg, data, addr, t_rx, advance)

    def answered(self, reply: bytes, t_wall: float) -> None:
        """The reply to the last admitted datagram was sent at ``t_wall`` (monotonic s)."""
        self._reply = reply
        self._t_last_reply = t_wall
        self.ring.append((t_wall, ("reply", self.last_ipoc), reply, "reply"))

    def check_lost(self, now: float) -> bool:
        """On a quiet socket at ``now`` (monotonic s): True when the connection is lost now."""
        if self.connected and self._silent(now, now):
            self._lose(now)
            return True
        return False

    # ------------------------------------------------------------------------------ private
    def _silent(self, t_rx: float, t_wall: float) -> bool:
        if self.lockstep:
            return t_wall - self._t_last_reply > self.lost_after_s()
        return t_rx - self._t_last_rx > self.lost_after_s()

    def _lose(self, t: float) -> None:
        self.connected = False
        self.counts["lost"] += 1
        self._dump("lost", t)

    def _lock_on(
        self, msg: RobMessage, data: bytes, addr: tuple[str, int], t_rx: float
    ) -> Admission:
        self.connected = True
        self.address = addr
        self.connections += 1
        self.increment = None
        self.last_ipoc = msg.ipoc
        self._reply = None
        self._t_last_rx = t_rx
        self._t_last_reply = math.inf if self.lockstep else -math.inf  # until the first reply
        self._t = 0.0 if self.lockstep else self._clock.reset(msg.ipoc, t_rx)
        self._delay = msg.delay
        self._delay_rule: str | None = None
        self.ring.append((t_rx, addr, data, NEW))
        return Admission(NEW, msg, t=self._t, dt=self.cycle_s)

    def _advance_bound(self, t_rx: float) -> float:
        """The largest IPOC advance the clock allows now."""
        per_cycle = self.increment or self.ipoc_max_increment
        if self.lockstep:  # the controller waits for each reply: one cycle per datagram
            cycles = 1.0
        else:
            cycle = min(self.cycle_s, self.cycle_measured_s or self.cycle_s)
            cycles = math.ceil(max(t_rx - self._t_last_rx, 0.0) / cycle)
        return per_cycle * (cycles + self.ipoc_slack_cycles)

    def _cycle(
        self, msg: RobMessage, data: bytes, addr: tuple[str, int], t_rx: float, advance: int
    ) -> Admission:
        previous = self.increment
        self.increment = advance if previous is None else math.gcd(previous, advance)
        g = 1 if previous is None else max(1, advance // self.increment)  # cycles since
        delay, before = msg.delay, self._delay if self._delay is not None else 0
        if delay < before:
            self._delay_rule = "consecutive"
        elif g == 1 and delay == before > 0:
            self._delay_rule = "cumulative"
        late = delay - before if self._delay_rule == "cumulative" else min(delay, g)
        applied = late <= g - 1  # the late cycles do not include the one we answered
        held = g > 1 or not applied
        self._delay = delay
        if self.lockstep:
            cycles = max(1, round(advance / self.increment))
            self._t += self.cycle_s * cycles
            dt = self.cycle_s
        else:
            self._t = self._clock.update(msg.ipoc, self.increment, t_rx)
            dt = self._clock.dt
        self._t_last_rx = t_rx
        self.last_ipoc = msg.ipoc
        self._reply = None
        verdict = "held" if held else CYCLE
        self.ring.append((t_rx, addr, data, verdict))
        if held:
            self.counts["missed_replies"] += 1
            self._dump("missed_reply", t_rx)
        return Admission(CYCLE, msg, t=self._t, dt=dt, applied=applied, held=held)

    def _drop(self, cause: str, data: bytes, addr: tuple[str, int], t_rx: float) -> Admission:
        self.counts[cause] += 1
        self.ring.append((t_rx, addr, bytes(data[:2048]), cause))
        self._dump(cause, t_rx)
        return Admission(DROP, cause=cause)

    def _dump(self, cause: str, t: float) -> None:
        if self.on_dump is None:
            return
        if t - self._last_dump.get(cause, -math.inf) < self.dump_interval_s:
            self.counts["dumps_suppressed"] += 1
            return
        self._last_dump[cause] = t
        self.on_dump(FaultDump(cause, t, tuple(self.ring)))
