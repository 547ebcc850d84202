"""Stroke outcome: from the ball and the racket at hitting to the returned ball's first landing.

The ball flies (drag, Magnus, gravity) until it meets the racket's plane, which moves at the
racket's constant linear velocity (its angular velocity over the few milliseconds of a stroke is
neglected). A ball whose centre meets the plane outside the blade ellipse is not hit. A hit ball
bounces off the racket (bounce model) and flies on until its centre comes down through the
table-surface plane z_T = r (the height of a ball resting on the table), wherever that is.

Reward parameters (Tebbe et al. 2021, R = -|g_d - g_a| - 0.07 h, lengths in mm there):
- landing point g_a: (x, y) where the returned ball's centre first crosses z_T = r downwards. A
  ball that reaches the net is taken to land at the net, (x_net, y at the net). A missed ball
  (not hit) flies on past the racket and lands where it crosses z_T = r behind it.
- h: the height z_T of the ball's centre above the table surface when it is halfway to the goal
  along x, at x = (x_contact + x_goal) / 2. A ball that never gets that far (it lands short or
  in the net) scores its highest point instead. For a miss, h is the missed ball's highest point.

Outcome flags (exactly one of landed_opponent, landed_own, landed_out, net, never for hit balls;
``hit`` false means the blade missed the ball).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ttdrake.physics import engine
from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.racket import racket_state_at_hit
from ttdrake.physics.validate import as_batch, as_rotations, check_outside_table


@dataclass(frozen=True)
class StrokeOutcome:
    """Per-stroke results (arrays of length N; positions in frame T, metres, times in s)."""

    hit: np.ndarray  # bool, the blade met the ball
    contact_point: np.ndarray  # (N, 3) ball centre at the racket contact (NaN for a miss)
    contact_time: np.ndarray  # s after the given ball state (NaN for a miss)
    landing_point: np.ndarray  # (N, 2) g_a, where z_T = r is crossed (NaN where "never")
    landing_time: np.ndarray  # s after the contact phase began (NaN where "never")
    height: np.ndarray  # h, m above the table surface
    net: np.ndarray  # bool, the returned ball reached the net
    landed_opponent: np.ndarray  # bool, first landing on the opponent's half (a valid return)
    landed_own: np.ndarray  # bool, first landing on the robot's own half
    landed_out: np.ndarray  # bool, first crossing of z_T = r off the table
    never: np.ndarray  # bool, no landing within the flight timeout
    steps: np.ndarray  # RK4 grid steps this stroke took (both phases)

    @property
    def returned(self) -> np.ndarray:
        """True for a valid return: hit, and first landing on the opponent's half."""
        return self.hit & self.landed_opponent


def _rows(
    ball: np.ndarray,
    p_TR: np.ndarray,
    R_TR: np.ndarray,
    v_TR: np.ndarray,
    goal_x: np.ndarray,
    config: PhysicsConfig,
) -> np.ndarray:
    n = ball.shape[0]
    rk = np.empty((n, engine.RACKET_COLS))
    rk[:, 0:3] = p_TR
    rk[:, 3:6] = v_TR
    rk[:, 6:9] = R_TR[:, :, 1]
    rk[:, 9:12] = R_TR[:, :, 2]
    n_r = np.ascontiguousarray(R_TR[:, :, 0])
    rows = np.empty((n, engine.SO_COLS))
    engine.stroke_batch(
        ball,
        rk,
        n_r,
        np.ascontiguousarray(goal_x, dtype=float),
        config.param_vector(),
        config.step,
        config.contact_timeout,
        config.flight_timeout,
        rows,
    )
    return rows


def stroke_outcome(
    ball: np.ndarray,
    p_TR: np.ndarray,
    R_TR: np.ndarray,
    v_TR: np.ndarray,
    goal_x: np.ndarray | float,
    config: PhysicsConfig | None = None,
) -> StrokeOutcome:
    """Outcomes of N strokes.

    ball: (N, 9) ball position, velocity, spin at t = 0 (frame T). p_TR, v_TR: (N, 3) blade centre
    and its linear velocity at t = 0; R_TR: (N, 3, 3) racket orientation (columns x_R = normal,
    y_R, z_R). goal_x: the goal's x_T for the height h (scalar or (N,)).
    """
    config = config or PhysicsConfig()
    ball = as_batch("ball state", ball, 9)
    n = ball.shape[0]
    check_outside_table("ball position", ball[:, :3], config.table, config.ball_radius)
    p_TR = as_batch("racket position p_TR", p_TR, 3, n)
    v_TR = as_batch("racket velocity v_TR", v_TR, 3, n)
    R_TR = as_rotations("racket orientation R_TR", R_TR, n)
    goal_x = np.broadcast_to(np.asarray(goal_x, dtype=float), (n,))
    if not np.isfinite(goal_x).all():
        raise ValueError("goal_x has a non-finite entry (NaN or inf)")
    rows = _rows(ball, p_TR, R_TR, v_TR, goal_x, config)
    return _outcome(rows, config)


def stroke_outcome_from_action(
    hit_state: np.ndarray,
    action: np.ndarray,
    goal_x: np.ndarray | float,
    config: PhysicsConfig | None = None,
) -> StrokeOutcome:
    """Outcomes of N strokes given the paper's action (alpha rad, beta rad, speed m/s).

    The racket meets the ball at its hitting state (``racket.racket_state_at_hit``): contact at
    t = 0 at the middle of the blade.
    """
    config = config or PhysicsConfig()
    hit_state = as_batch("hit state", hit_state, 9)
    action = as_batch("action", action, 3, hit_state.shape[0])
    p_TR, R_TR, v_TR = racket_state_at_hit(
        hit_state[:, :3], hit_state[:, 3:6], action, config.ball_radius
    )
    return stroke_outcome(hit_state, p_TR, R_TR, v_TR, goal_x, config)


def return_outcome(
    ball: np.ndarray,
    hit: bool,
    x_contact: float,
    goal_x: float,
    config: PhysicsConfig | None = None,
    z_max_before: float = -np.inf,
) -> StrokeOutcome:
    """The outcome of one ball already past the racket: the second phase of ``stroke_outcome``.

    ``ball`` (9,) is a returned (``hit``) or missed ball's state some time after the contact,
    with no further racket contact to come, and not yet halfway to the goal; ``x_contact`` (m)
    the ball centre's x_T at the contact (for h; unused for a miss); ``z_max_before`` (m) its
    highest centre height between the contact and ``ball`` (for an h that falls back on the
    highest point). The landing, h and the flags follow exactly the
    definitions above (the same compiled code as ``stroke_outcome``), so a closed-loop
    simulation that measures its returns with this function scores them as the one-step
    environment does. ``contact_point`` / ``contact_time`` are NaN (not known here) and
    ``landing_time`` counts from ``ball``'s time.
    """
    config = config or PhysicsConfig()
    s = as_batch("ball state", ball, 9)[0].copy()
    if not (np.isfinite(x_contact) or not hit) or not np.isfinite(goal_x):
        raise ValueError("return_outcome: x_contact (for a hit) and goal_x must be finite")
    if hit and s[0] >= 0.5 * (x_contact + goal_x):
        raise ValueError(
            "return_outcome: the ball is already halfway to the goal; pass a state before"
        )
    row = np.full((1, engine.SO_COLS), np.nan)
    row[0, engine.SO_HIT] = 1.0 if hit else 0.0
    engine.return_flight(
        s,
        bool(hit),
        float(x_contact),
        float(goal_x),
        float(z_max_before),
        config.param_vector(),
        config.step,
        config.flight_timeout,
        row[0],
    )
    return _outcome(row, config)


def _outcome(rows: np.ndarray, config: PhysicsConfig) -> StrokeOutcome:
    table = config.table
    hit = rows[:, engine.SO_HIT] > 0.5
    end = rows[:, engine.SO_END]
    landing = rows[:, [engine.SO_LX, engine.SO_LY]]
    net = end == engine.END_NET
    never = end == engine.END_NEVER
    landed = end == engine.END_LANDED
    lx, ly = landing[:, 0], landing[:, 1]
    with np.errstate(invalid="ignore"):
        opp = landed & table.on_opponent_half(lx, ly)
        own = landed & table.on_robot_half(lx, ly)
    return StrokeOutcome(
        hit=hit,
        contact_point=np.where(
            hit[:, None], rows[:, [engine.SO_CX, engine.SO_CY, engine.SO_CZ]], np.nan
        ),
        contact_time=np.where(hit, rows[:, engine.SO_CT], np.nan),
        landing_point=landing,
        landing_time=rows[:, engine.SO_LT],
        height=rows[:, engine.SO_H],
        net=net,
        landed_opponent=opp,
        landed_own=own,
        landed_out=landed & ~opp & ~own,
        never=never,
        steps=rows[:, engine.SO_STEPS].astype(np.int64),
    )
