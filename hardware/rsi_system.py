"""Drake LeafSystem that exposes the RSI driver with the simulated arm's port names.

Ports (ARCHITECTURE.md):

- input ``arm.position_commanded``: KR6 joint command (rad, 6), sampled every ``period_s``;
- output ``arm.position_measured``: the controller's AIPos (rad, 6);
- output ``arm.velocity_estimated``: joint velocity from successive AIPos (rad/s, 6);
- output ``arm.time_measured``: when that measurement was received (``time.monotonic`` s, or
  the driver's virtual time in lock-step, 1); not part of the shared port table, kept for latency
  compensation downstream;
- output ``arm.clock_offset``: the driver's clock minus context time (s, 1), the offset the
  commands are stamped with (NaN before the first update); the hardware plant maps camera
  capture times onto the diagram clock with it.

Before the first measurement ``arm.position_measured`` is ``q_initial``, by default the ready pose
:data:`~ttdrake.kinematics.kr6.Q_READY`, where RSI starts.

With a lock-step driver (``RsiDriverConfig.lockstep``) the offset is 0: context time is the
driver's virtual time, the diagram's t = 0 being the session's first datagram. Each update then
hands over the command and waits for the state of its own cycle (``RsiDriver.wait_for_time``), so
the run does not depend on thread scheduling and the Simulator need not be paced at real time.

The system is discrete at a fixed rate. Its discrete state holds the latest measurement
``[q (6), v (6), t_measured (1)]`` and the offset between ``time.monotonic`` and context time
(set at the first update), so outputs depend on state only (no feedthrough from the command, which
keeps a closed loop plant -> controller -> plant free of algebraic loops).

The driver handle is the only thing held outside the context. It is an external resource, like a
socket or a camera: the controller needs an answer every 4 ms whether or not the Simulator is
advancing, so the driver runs in its own thread and cannot be part of the (copyable, rewindable)
context. The system only hands commands to it and copies its measurements into state.
"""

from __future__ import annotations

import time

import numpy as np
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from ttdrake.hardware.rsi_driver import RsiDriver
from ttdrake.kinematics.kr6 import Q_READY


class RsiArmSystem(LeafSystem):
    """The hardware arm: sends ``arm.position_commanded`` to the RSI driver, reads its state."""

    def __init__(
        self,
        driver: RsiDriver,
        period_s: float = 0.004,
        q_initial: np.ndarray | None = None,
    ) -> None:
        super().__init__()
        self._driver = driver
        q0 = np.asarray(Q_READY if q_initial is None else q_initial, dtype=float)
        self._command = self.DeclareVectorInputPort("arm.position_commanded", 6)
        self._meas = self.DeclareDiscreteState(np.concatenate([q0, np.zeros(6), [-np.inf]]))
        self._clock = self.DeclareDiscreteState(np.array([np.nan]))
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        state = {self.xd_ticket()}
        self.DeclareVectorOutputPort(
            "arm.position_measured", 6, self._calc_q, prerequisites_of_calc=state
        )
        self.DeclareVectorOutputPort(
            "arm.velocity_estimated", 6, self._calc_v, prerequisites_of_calc=state
        )
        self.DeclareVectorOutputPort(
            "arm.time_measured", 1, self._calc_t, prerequisites_of_calc=state
        )
        self.DeclareVectorOutputPort(
            "arm.clock_offset", 1, self._calc_offset, prerequisites_of_calc=state
        )

    @property
    def driver(self) -> RsiDriver:
        return self._driver

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        t = context.get_time()
        lockstep = self._driver.config.lockstep
        offset = context.get_discrete_state(self._clock).get_value()[0]
        if np.isnan(offset):
            offset = 0.0 if lockstep else time.monotonic() - t
            discrete_state.set_value(self._clock, [offset])
        if self._command.HasValue(context):
            q_cmd = self._command.Eval(context)
            # Stamp the command with its context time mapped onto the driver's clock: a jitter
            # free sample time. If the Simulator falls behind real time, commands look old and
            # the driver's watchdog treats them as stale, as it should.
            self._driver.set_command(q_cmd, offset + t)
        elif lockstep:
            raise RuntimeError("a lock-step RSI arm needs arm.position_commanded connected")
        if lockstep:
            # Command first, then wait, so that no order of the threads can deadlock. Datagram j
            # (virtual time t_j = t) is answered once a command stamped >= t_j - command_delay_s
            # is held: with a delay of one cycle (0.004 s) that is the previous update's command
            # (at j = 0, t_0 - delay < 0 and the one just set), with 0 the one just set. Either
            # way the wait ends as soon as the controller delivers datagram j. Waiting before
            # setting the command would deadlock with a delay of 0 (datagram j waits for the
            # command, the command for datagram j) and at j = 0 for any delay (no command yet),
            # each time until the lock-step timeout. The order changes nothing that is sent: the
            # command is the input's value at t, which cannot depend on the state read below
            # (the outputs depend on the state before this update only). The state read is that
            # of datagram j even when the driver has answered j + 1 already (with the one-cycle
            # delay it may: j + 1 needs only the command just set), so the run is deterministic.
            s = self._driver.wait_for_time(t, self._driver.config.lockstep_timeout_s)
        else:
            s = self._driver.state()
        if np.all(np.isfinite(s.q_measured)):
            discrete_state.set_value(
                self._meas, np.concatenate([s.q_measured, s.v_estimated, [s.t_measured]])
            )

    def _calc_q(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state(self._meas).get_value()[:6])

    def _calc_v(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state(self._meas).get_value()[6:12])

    def _calc_t(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state(self._meas).get_value()[12:])

    def _calc_offset(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state(self._clock).get_value())
