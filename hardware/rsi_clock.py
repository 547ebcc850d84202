"""The controller's cycle clock, rebuilt from IPOC and the kernel receive stamps (real time).

A datagram's receive stamp is its send time plus a delay that varies (the network, the
controller's send path, the PC's interrupt handling): sampling the diagram's command at the raw
stamps turns that jitter into acceleration steps. The controller itself cycles evenly, and IPOC
counts its cycles, so :class:`CycleClock` gives each datagram the time of its cycle instead:

- the period: seconds per IPOC unit, the median of the last :data:`PERIOD_SAMPLES` stamp
  intervals (each divided by its IPOC advance). Within :data:`SNAP` of the configured cycle, or
  before :data:`MIN_SAMPLES` intervals, it is taken as exactly the configured cycle (a KRC cycles
  at its IPO period), else the median (a controller or simulator on another cycle);
- the origin: the stamps' lower envelope. Delays only ever add, so the earliest-looking datagram
  is the best anchor; the origin follows a lower one at once and creeps up by
  :data:`CREEP` of a cycle per cycle (clock drift between the controller and the PC), and it stays
  within :data:`MAX_LAG_CYCLES` cycles of the newest stamp (after a stall of the controller's own
  schedule, which only the emulator has);
- the cycle the guard's limits apply to: the configured cycle, or, when the measured one is
  shorter by more than :data:`FASTER`, the lower quartile of the measured intervals (never more
  than the controller's real cycle, so a faster controller never gets steps meant for a longer
  cycle; a late datagram never makes a cycle longer).

Times in monotonic s.
"""

from __future__ import annotations

from collections import deque

#: Stamp intervals the period is the median of.
PERIOD_SAMPLES = 63
#: A measured period within this fraction of the configured cycle is the configured cycle.
SNAP = 0.05
#: The clock takes another period than the configured one only from this many intervals on.
MIN_SAMPLES = 8
#: A measured cycle shorter than the configured one by more than this fraction is used for the
#: guard's limits.
FASTER = 0.02
#: The origin rises by at most this fraction of a cycle per cycle (clock drift, 100 ppm).
CREEP = 1e-4
#: The clock is never more than this many cycles behind the newest receive stamp.
MAX_LAG_CYCLES = 2.0


class CycleClock:
    """Cycle times of one connection; see the module docstring."""

    def __init__(self, cycle_s: float) -> None:
        self.cycle_s = cycle_s
        self._units: deque[float] = deque(maxlen=PERIOD_SAMPLES)  #: s per IPOC unit
        self._ipoc0 = 0
        self._origin = 0.0  #: the clock time of IPOC ipoc0 (s)
        self._t_rx = 0.0
        self._ipoc = 0
        self.unit_s: float | None = None  #: seconds per IPOC unit in use (None: not measured)
        self.dt = cycle_s  #: the cycle the guard's limits apply to now (s)
        self.measured_cycle_s: float | None = None  #: the median cycle (s)

    def reset(self, ipoc: int, t_rx: float) -> float:
        """A new connection, its first datagram at ``t_rx``; returns its time (``t_rx``)."""
        self._units.clear()
        self._ipoc0 = self._ipoc = ipoc
        self._origin = self._t_rx = t_rx
        self.unit_s = None
        self.dt = self.cycle_s
        self.measured_cycle_s = None
        return t_rx

    def update(self, ipoc: int, increment: int, t_rx: float) -> float:
        """The time of the cycle with ``ipoc``, received at ``t_rx``; ``increment`` is the
        learned IPOC increment per cycle. Also updates :attr:`dt`."""
        advance = ipoc - self._ipoc
        m_previous = self._ipoc - self._ipoc0
        interval = t_rx - self._t_rx
        if advance > 0 and interval > 0.0:
            self._units.append(interval / advance)
        self._ipoc, self._t_rx = ipoc, t_rx
        units = sorted(self._units)
        if not units:
            return t_rx
        median = increment * units[len(units) // 2]
        self.measured_cycle_s = median
        off = abs(median - self.cycle_s) > SNAP * self.cycle_s
        cycle = median if off and len(units) >= MIN_SAMPLES else self.cycle_s
        unit = cycle / increment
        if self.unit_s is not None and unit != self.unit_s:
            # The period in use changed: keep the previous cycle's time where it was.
            self._origin += m_previous * (self.unit_s - unit)
        self.unit_s = unit
        faster = median < (1.0 - FASTER) * self.cycle_s
        self.dt = min(self.cycle_s, increment * units[len(units) // 4]) if faster else self.cycle_s
        m = ipoc - self._ipoc0
        arrival = t_rx - m * unit  # the origin this datagram alone would give
        creep = CREEP * unit * advance
        self._origin = min(max(self._origin + creep, arrival - MAX_LAG_CYCLES * cycle), arrival)
        return self._origin + m * unit
