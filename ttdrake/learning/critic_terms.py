"""The critic's differentiable terms: the model-prior features (``AprgConfig.critic_prior``) and
the paper's reward of the predicted reward parameters, on torch tensors.

The critic predicts reward parameters scaled by ``PARAM_CENTRE`` / ``PARAM_SCALE``; the
post-optimisation and the actor's training differentiate ``predicted_cost`` of them.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import torch

from ttdrake.learning.problem import (
    ACTION_HIGH,
    ACTION_LOW,
    STATE_CENTRE,
    STATE_SCALE,
)
from ttdrake.learning.reward import HEIGHT_WEIGHT
from ttdrake.physics.table import BALL_RADIUS

# Scaling of the critic's targets: (landing x - 2.2) / 0.5, landing y / 0.5, h / 0.3.
PARAM_CENTRE = np.array([2.2, 0.0, 0.0])
PARAM_SCALE = np.array([0.5, 0.5, 0.3])
N_PRIOR_FEATURES = 5
_GRAVITY = 9.81


@dataclass(frozen=True)
class _Constants:
    """The numbers in ``prior_features`` and ``predicted_cost`` as tensors of one dtype, made
    once: a Python float or numpy array in a torch expression becomes a new tensor on every call
    and, on tensors of 3 elements, that costs more than the arithmetic. The results are those of
    the literals to the bit: scaling by 0.5 is exact, so (a + 1) half_span = 0.5 (a + 1) (high -
    low), and dividing by ``feature_scale`` = (5, 5, 5, 0.5, 0.5) is the formula's two divisions
    in one."""

    state_centre: torch.Tensor
    state_scale: torch.Tensor
    action_low: torch.Tensor
    half_span: torch.Tensor
    land_centre: torch.Tensor
    feature_scale: torch.Tensor
    param_centre: torch.Tensor
    param_scale: torch.Tensor
    one: torch.Tensor
    two: torch.Tensor
    gravity: torch.Tensor
    eps_sqrt: torch.Tensor
    eps_dist: torch.Tensor
    height_weight: torch.Tensor
    clip_lo: torch.Tensor
    clip_hi: torch.Tensor


@functools.cache
def _constants(dtype: torch.dtype) -> _Constants:
    def t(x: object) -> torch.Tensor:
        return torch.tensor(x, dtype=dtype)

    low = t(ACTION_LOW)
    return _Constants(
        state_centre=t(STATE_CENTRE),
        state_scale=t(STATE_SCALE),
        action_low=low,
        half_span=0.5 * (t(ACTION_HIGH) - low),
        land_centre=t([2.2, 0.0]),
        feature_scale=t([5.0, 5.0, 5.0, 0.5, 0.5]),
        param_centre=t(PARAM_CENTRE),
        param_scale=t(PARAM_SCALE),
        one=t(1.0),
        two=t(2.0),
        gravity=t(_GRAVITY),
        eps_sqrt=t(1e-6),
        eps_dist=t(1e-8),
        height_weight=t(HEIGHT_WEIGHT),
        clip_lo=t(-5.0),
        clip_hi=t(5.0),
    )


# The action-independent part of the prior features: hitting point (x, y) in m, ball velocity in
# m/s and 2 g (z - ball radius) in m^2/s^2, each (N, .), from ``prior_state_terms``.
PriorTerms = tuple[torch.Tensor, torch.Tensor, torch.Tensor]


def prior_features(s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """A rough, differentiable model of the return, as extra critic inputs (N, 5).

    From the scaled hitting state and the normalised action: the racket normal n(alpha, beta),
    the paper's elastic racket bounce v' = v + 2 ((v_R - v) . n) n, and the drag-free ballistic
    landing point of v' from the hitting point. Drag, Magnus, spin and the real bounce laws are
    left for the network to learn as corrections. Returns v' / 5 m/s and (landing - (2.2, 0)) /
    0.5 m, clipped to a few units so that wild actions do not produce huge inputs.
    """
    return prior_features_from(prior_state_terms(s), a)


def prior_state_terms(s: torch.Tensor) -> PriorTerms:
    """The part of ``prior_features`` that depends on the scaled state alone: computed once per
    post-optimisation rather than once per step."""
    k = _constants(s.dtype)
    x = s * k.state_scale + k.state_centre
    height = torch.clamp(x[..., 2:3] - BALL_RADIUS, min=0.0)
    return x[..., 0:2], x[..., 3:6], 2.0 * _GRAVITY * height


def prior_features_from(terms: PriorTerms, a: torch.Tensor) -> torch.Tensor:
    """``prior_features`` of the normalised actions ``a`` from ``prior_state_terms(s)``."""
    k = _constants(a.dtype)
    p_xy, v, lift = terms
    u = k.action_low + (a + k.one) * k.half_span
    alpha, beta, speed = u.unbind(-1)
    n = torch.stack(
        [torch.cos(beta) * torch.cos(alpha), torch.cos(beta) * torch.sin(alpha), torch.sin(beta)],
        -1,
    )
    zero = torch.zeros_like(speed)
    v_r = torch.stack([speed, zero, zero], -1)
    v_out = v + k.two * ((v_r - v) * n).sum(-1, keepdim=True) * n
    vz = v_out[..., 2:3]
    t_land = (vz + torch.sqrt(vz**2 + lift + k.eps_sqrt)) / k.gravity
    land = p_xy + v_out[..., :2] * t_land
    feats = torch.cat([v_out, land - k.land_centre], -1) / k.feature_scale
    return torch.clamp(feats, k.clip_lo, k.clip_hi)


def predicted_reward(params_scaled: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """R(Q, g) = -|g - g_a| - 0.07 h from scaled critic outputs; goal in metres."""
    return -predicted_cost(params_scaled, goal)


def predicted_cost(params_scaled: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """-R(Q, g) = |g - g_a| + 0.07 h, to the last bit (rounding is symmetric in sign); the
    post-optimisation minimises it, one negation fewer per step."""
    k = _constants(params_scaled.dtype)
    p = params_scaled * k.param_scale + k.param_centre
    p_xy, h = p.split([2, 1], -1)
    d = goal - p_xy
    return torch.sqrt((d * d).sum(-1) + k.eps_dist) + k.height_weight * h.squeeze(-1)
