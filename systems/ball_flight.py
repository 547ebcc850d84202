"""BallFlight: the ball's flight, bounces and racket contact as a discrete Drake system.

Discrete at a fixed period (no Python continuous state): each periodic update advances the ball
with the compiled engine of ``ttdrake.physics``, which integrates RK4 steps and applies every
table, net, floor and racket bounce as a state reset at its located contact instant inside the
period. So the system's trajectory equals the batch physics' to rounding.

Ports
- input ``racket_pose`` (abstract RigidTransform X_TR, optional): the racket frame R (blade
  centre, x_R the face normal) in the table frame T, sampled at the start of each period.
- input ``racket_velocity`` (6, optional): the racket frame's spatial velocity in T as Drake
  orders it, [w_TR; v_TR]. The contact uses the velocity of the blade point the ball meets,
  v_TR + w_TR x r (r from the blade centre to the ball centre's projection onto the blade
  plane), not only the centre's: the blade turns during a stroke, so a ball met off-centre
  meets a point moving differently from the centre. Over one period the blade then translates at
  that velocity (its turn within one 1 ms period, at most about 0.6 deg at 10 rad/s, is
  neglected).
- output ``ball_state`` (9): p_TB, v_TB, w_B (m, m/s, rad/s), the true state (ground truth).
- output ``ball_at_rest`` (1): 1 once the ball has come to rest on a surface, or while it is
  parked out of the scene between balls (``park``).
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.engine import STATUS_REST
from ttdrake.physics.simulate import advance
from ttdrake.physics.validate import as_batch, check_outside_table

#: Where a parked ball waits (m, frame T): 10 m below the table, under the floor, out of every
#: camera's view.
PARKED_POSITION = np.array([0.0, 0.0, -10.0])


class BallFlight(LeafSystem):
    """Discrete-time ball flight with located contacts (see module docstring)."""

    def __init__(
        self,
        config: PhysicsConfig | None = None,
        period: float = 1e-3,
        initial_state: np.ndarray | None = None,
        parked: bool = False,
    ) -> None:
        super().__init__()
        self._config = config or PhysicsConfig()
        if not (np.isfinite(period) and period > 0.0):
            raise ValueError(f"BallFlight period must be > 0, got {period!r}")
        self._period = float(period)
        self._prm = self._config.param_vector()
        x0 = np.zeros(10)
        if initial_state is not None:
            x0[:9] = self._checked(initial_state)
        elif parked:  # out of play until a ball is placed with set_ball_state
            x0[:3] = PARKED_POSITION
            x0[9] = 1.0
        else:
            x0[:3] = (1.0, 0.0, 0.5)
        self._state_index = self.DeclareDiscreteState(x0)
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._update)
        self._racket_pose = self.DeclareAbstractInputPort(
            "racket_pose", AbstractValue.Make(RigidTransform())
        )
        self._racket_velocity = self.DeclareVectorInputPort("racket_velocity", 6)
        self.DeclareVectorOutputPort(
            "ball_state", 9, self._calc_state, prerequisites_of_calc={self.xd_ticket()}
        )
        self.DeclareVectorOutputPort(
            "ball_at_rest", 1, self._calc_rest, prerequisites_of_calc={self.xd_ticket()}
        )

    @property
    def period(self) -> float:
        return self._period

    def _checked(self, state: np.ndarray) -> np.ndarray:
        s = as_batch("BallFlight initial state", state, 9)
        check_outside_table(
            "BallFlight initial position", s[:, :3], self._config.table, self._config.ball_radius
        )
        return s[0]

    def set_ball_state(self, context: Context, state: np.ndarray) -> None:
        """Place the ball (p, v, w; frame T) in ``context`` and clear its at-rest flag."""
        x = np.zeros(10)
        x[:9] = self._checked(state)
        context.get_mutable_discrete_state(self._state_index).SetFromVector(x)

    def park(self, context: Context) -> None:
        """Take the ball out of play: at rest at ``PARKED_POSITION`` until ``set_ball_state``."""
        x = np.zeros(10)
        x[:3] = PARKED_POSITION
        x[9] = 1.0
        context.get_mutable_discrete_state(self._state_index).SetFromVector(x)

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        x = context.get_discrete_state(self._state_index).get_value()
        if x[9] > 0.5:
            return  # at rest: nothing moves
        racket = None
        if x[0] < RACKET_REACH_X and self._racket_pose.HasValue(context):
            X_TR = self._racket_pose.Eval(context)
            V = (
                self._racket_velocity.Eval(context)
                if self._racket_velocity.HasValue(context)
                else np.zeros(6)
            )
            racket = contact_racket(
                x[:9], X_TR, np.asarray(V, dtype=float), self._config.ball_radius
            )
        state, status, _ = advance(x[:9], self._period, self._config, racket, self._prm)
        new = np.empty(10)
        new[:9] = state
        new[9] = 1.0 if status == STATUS_REST else 0.0
        discrete_state.get_mutable_vector(self._state_index).SetFromVector(new)

    def _calc_state(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state(self._state_index).get_value()[:9])

    def _calc_rest(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, context.get_discrete_state(self._state_index).get_value()[9])


#: m, x_T beyond which the racket's inputs are not read (a ball there cannot meet the blade within
#: one period). The arm's A1 axis stands 0.78 m behind the end line, the racket centre is at
#: most 0.9015 + 0.08 + 0.16 m from it and the blade reaches 0.08 m beyond: x_T < 0.47 m.
RACKET_REACH_X = 0.6

#: m, deepest a ball may be found behind the blade plane at the start of a period and still count as
#: meeting the blade there (see ``contact_racket``)
TUNNEL_DEPTH = 0.002


def contact_racket(
    ball: np.ndarray, X_TR: RigidTransform, V_TR: np.ndarray, radius: float = 0.02
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(p_TR, R_TR, v_TC) for the engine: the blade's pose and the velocity of its point C nearest
    the ball centre B (its projection onto the blade plane), v_TC = v_TR + w_TR x p_RC (m/s).
    ``ball`` is the ball's state (p_TB, v_TB, ...; frame T), ``V_TR`` = [w_TR; v_TR].

    Within a period the engine moves the blade plane at v_TC; at the next period the plane is
    sampled afresh from the arm. A turning blade's true plane differs from that straight-line
    motion by up to w^2 |p_RC| h^2 / 2 (10 um at 20 rad/s, 5 cm off-centre, 1 ms), so a ball
    about to meet the blade can be found just behind the freshly sampled plane. A ball at most
    ``TUNNEL_DEPTH`` behind it and still moving into it counts as meeting it now: the plane is
    moved back to the ball for this period (the engine still checks the blade ellipse)."""
    R_TR = X_TR.rotation().matrix()
    p_TR = X_TR.translation()
    n = R_TR[:, 0]
    d = ball[0:3] - p_TR
    depth = d @ n - radius  # signed distance of the ball's surface from the blade plane
    p_RC = d - (d @ n) * n
    w = V_TR[0:3]
    v_TC = V_TR[3:6] + np.array(
        [
            w[1] * p_RC[2] - w[2] * p_RC[1],
            w[2] * p_RC[0] - w[0] * p_RC[2],
            w[0] * p_RC[1] - w[1] * p_RC[0],
        ]
    )  # w x p_RC
    if -TUNNEL_DEPTH < depth < 0.0 and (ball[3:6] - v_TC) @ n < 0.0:
        p_TR = p_TR + (depth - 1e-12) * n
    return p_TR, R_TR, v_TC
