"""The full-model prior of the critic (``AprgConfig.critic_model``): the library's own stroke
physics as the critic's base, with the world's uncertain constants fitted from the returns.

    Q(s, a) = M(s, a; theta) + r(s, a)

- M: the stroke outcome of ``ttdrake.physics.stroke`` (flight with drag and Magnus, the racket
  and table impact laws, the landing and h), flown by the compiled engine from the library's
  nominal constants, batched. It is not a second copy of the physics: the engine is the model
  (one source), and ``PriorFunction`` makes it a torch autograd function whose Jacobian w.r.t.
  the action is the engine's central differences (the outcome is smooth in the action away from
  the net and the blade's edge, where a column is set to zero).
- theta (``FIT_NAMES``): the racket's restitution and friction, the mount's yaw and pitch error,
  and the offset of the observed hitting position from the true one: fitted to the stored returns
  by robust least squares (``fit``), regularised towards the nominal values. Drag, Magnus and the
  table's height are not fitted; the residual takes up what they leave.
- r: the critic network, trained on the residual (stored reward parameters minus M); it starts
  at zero, so the agent acts on the model from its first ball.

The racket is aimed where the agent sees the ball; the ball itself is ``offset`` away from that,
as in ``ttdrake.learning.worlds``. Units SI; M's outputs are the critic's scaled parameters.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch
from scipy.optimize import least_squares

from ttdrake.learning.critic_terms import PARAM_CENTRE, PARAM_SCALE
from ttdrake.learning.problem import ACTION_HIGH, ACTION_LOW
from ttdrake.learning.reward import finite_landing
from ttdrake.physics.bounce import ContactParams, bounce_model
from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.stroke import stroke_outcome
from ttdrake.scenarios.noise import NoiseProfile, executed_racket_state

FIT_NAMES = (
    "racket_restitution",
    "racket_friction",
    "mount_alpha",  # rad
    "mount_beta",  # rad
    "offset_x",  # m, observed minus true hitting position
    "offset_y",
    "offset_z",
)
FIT_LOWER = np.array([0.3, 0.0, -0.1, -0.1, -0.05, -0.05, -0.05])
FIT_UPPER = np.array([1.0, 1.5, 0.1, 0.1, 0.05, 0.05, 0.05])
# How far from the nominal value each parameter is expected (the fit's regularisation, one sigma).
FIT_SIGMA = np.array([0.1, 0.3, np.deg2rad(2.0), np.deg2rad(2.0), 0.02, 0.02, 0.02])
MODEL_STEP = 5e-3  # s, the model's RK4 step: contacts are located inside it, as at 1 ms
FD_STEP = 1e-3  # normalised action units, the central differences' half step
FIT_SCALE = 0.1  # scaled parameter units (5 cm of landing), the robust loss's inlier scale


def nominal_theta(bounce: str) -> np.ndarray:
    """The library's values of ``FIT_NAMES`` for the named bounce model: no mount error, no
    offset."""
    racket = bounce_model(bounce).racket
    return np.array([racket.restitution, racket.friction, 0.0, 0.0, 0.0, 0.0, 0.0])


class ModelPrior:
    """M(s, a; theta) for the named nominal bounce model; ``theta`` starts at the nominal values.
    h depends on the goal's x_T (halfway to it): every call takes it per stroke (the network
    part of the critic does not see the goal, the model does)."""

    def __init__(self, bounce: str) -> None:
        self.bounce = bounce
        self.theta0 = nominal_theta(bounce)
        self.theta = self.theta0.copy()

    def physics(self, theta: np.ndarray | None = None) -> PhysicsConfig:
        """The model's PhysicsConfig: the library's flight constants and bounce laws, the racket
        contact of ``theta``."""
        theta = self.theta if theta is None else theta
        model = bounce_model(self.bounce)
        racket = ContactParams(restitution=float(theta[0]), friction=float(theta[1]))
        return PhysicsConfig(bounce=replace(model, racket=racket), step=MODEL_STEP)

    def outcome(
        self,
        state: np.ndarray,
        action: np.ndarray,
        goal_x: np.ndarray,
        theta: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Reward parameters (N, 3) (landing x, y, h; m) of physical actions (N, 3) on observed
        hitting states (N, 9) for goals at x_T = goal_x (N,), and each stroke's kind (N,) (0
        landed, 1 net, 2 never landed, 3 missed) for the Jacobian's mask. A ball that never
        lands is put 1 m beyond the goal, as the learning problem does."""
        theta = self.theta if theta is None else theta
        state = np.asarray(state, dtype=float)
        u = np.asarray(action, dtype=float) + np.array([theta[2], theta[3], 0.0])
        config = self.physics(theta)
        ball = state.copy()
        ball[:, :3] -= theta[4:7]
        # aimed where the ball is seen, executed exactly (the learning problem's arm, no noise)
        p_TR, R_TR, v_TR = executed_racket_state(
            ball, u, NoiseProfile(), None, config.ball_radius, observed_state=state
        )
        goal = np.column_stack([np.broadcast_to(goal_x, len(state)), np.zeros(len(state))])
        out = stroke_outcome(ball, p_TR, R_TR, v_TR, goal[:, 0], config)
        params = np.column_stack([finite_landing(out.landing_point, goal), out.height])
        kind = np.where(~out.hit, 3, np.where(out.never, 2, np.where(out.net, 1, 0)))
        return params, kind

    def scaled(
        self, state: np.ndarray, a: np.ndarray, goal_x: np.ndarray, jacobian: bool
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """M in the critic's scaled units (N, 3) for normalised actions a (N, 3) (mapped without
        clipping), and with ``jacobian`` its derivative (N, 3, 3) w.r.t. a by central
        differences, all 7 strokes per state in one engine call."""
        a = np.asarray(a, dtype=float)
        n = len(a)
        steps = [np.zeros(3)]
        if jacobian:
            for j in range(3):
                e = np.zeros(3)
                e[j] = FD_STEP
                steps += [e, -e]
        aa = np.concatenate([a + d for d in steps])
        u = ACTION_LOW + 0.5 * (aa + 1.0) * (ACTION_HIGH - ACTION_LOW)
        k = len(steps)
        params, kind = self.outcome(np.tile(state, (k, 1)), u, np.tile(goal_x, k))
        y = ((params - PARAM_CENTRE) / PARAM_SCALE).reshape(len(steps), n, 3)
        kind = kind.reshape(len(steps), n)
        if not jacobian:
            return y[0], None
        J = np.empty((n, 3, 3))
        for j in range(3):
            col = (y[1 + 2 * j] - y[2 + 2 * j]) / (2.0 * FD_STEP)
            smooth = (kind[1 + 2 * j] == kind[0]) & (kind[2 + 2 * j] == kind[0])
            J[:, :, j] = np.where(smooth[:, None], col, 0.0)
        return y[0], J

    def fit(
        self, state: np.ndarray, action: np.ndarray, goal_x: np.ndarray, params: np.ndarray
    ) -> np.ndarray:
        """theta fitted to stored strokes: observed hitting states (N, 9), physical actions
        (N, 3), their goals' x_T (N,) and reward parameters (N, 3) (m). Robust least squares
        (soft L1 at ``FIT_SCALE``) on the scaled parameters, plus the pull towards the nominal
        values (``FIT_SIGMA``); sets and returns ``self.theta``."""

        def residual(theta: np.ndarray) -> np.ndarray:
            pred, _ = self.outcome(state, action, goal_x, theta)
            r = ((pred - params) / PARAM_SCALE / FIT_SCALE).ravel()
            # soft L1 on the data (as least_squares' loss would), squares on the regulariser
            r = np.sign(r) * np.sqrt(2.0 * (np.sqrt(1.0 + r * r) - 1.0))
            return np.concatenate([r, (theta - self.theta0) / FIT_SIGMA])

        x0 = np.clip(self.theta, FIT_LOWER, FIT_UPPER)
        sol = least_squares(
            residual, x0, bounds=(FIT_LOWER, FIT_UPPER), x_scale=FIT_SIGMA, max_nfev=40
        )
        self.theta = sol.x
        return self.theta


class PriorFunction(torch.autograd.Function):
    """M(s, a) as a torch function of the normalised action a (N, 3): the value from the engine,
    the gradient through ``ModelPrior.scaled``'s Jacobian. ``state`` (N, 9), the observed
    hitting states in physical units, and ``goal_x`` (N,) (m) are numpy constants here."""

    @staticmethod
    def forward(
        ctx, a: torch.Tensor, state: np.ndarray, goal_x: np.ndarray, prior: ModelPrior
    ) -> torch.Tensor:
        need = bool(ctx.needs_input_grad[0])
        y, J = prior.scaled(state, a.detach().double().numpy(), goal_x, jacobian=need)
        if need:
            ctx.save_for_backward(torch.as_tensor(J, dtype=a.dtype))
        return torch.as_tensor(y, dtype=a.dtype)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        (J,) = ctx.saved_tensors
        return torch.einsum("ni,nij->nj", grad, J), None, None, None
