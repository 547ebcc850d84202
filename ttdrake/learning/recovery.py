"""The agent's watch on its own returns: the collapse signal and the recovery from it.

The learning issue's lock-up (seed 106): right after the warm-up the actor saturated at a
corner of the action box (tanh pre-activations of 7-9: no gradient to leave by), and the
critic's reward there rose towards the corner (balls hit down into the robot's own half "land"
near the net whatever beta), so the post-optimisation's ascent from mu(s, g) climbed into that
false optimum and stayed, although the critic knew actions that returned the ball. The
post-optimisation's extra starts (``AprgConfig.post_opt_starts``) prevent it; what follows
notices and leaves a collapse from any cause.

A run has collapsed when, after the warm-up, fewer than half of the last COLLAPSE_WINDOW balls
were returned (:func:`collapsed`). A stuck run looks like this (the learning issue's lock-up
returned none from ball 31 on); so does a run still learning a hard world, which is why the
progress line calls it a warning, not a verdict.

The agent reads the signal from its own buffer, not from a flag its caller passes: a ball was
returned when its stored landing point lies on the opponent's half (:func:`returned_from_params`,
the table's ``on_opponent_half``, which is also how the physics decides ``returned``). So the
robot, whose reward parameters come from the tracker, watches exactly what it learns from.

While the signal is up, an exploring ``AprgAgent.act`` stops trusting its actor and
post-optimisation and explores around the stored actions that returned a ball: the one the
critic rates best for this (s, g), among the returned ones of the last RECOVERY_POOL stored,
plus Gaussian noise of ``AprgConfig.recovery_std`` (normalised units); with none returned, it
explores as in the warm-up. And on the ball that raises the signal, the agent draws its actor
afresh (:func:`reinitialise`, seeded by the seed and the episode) with a new optimiser: the
lock-up's actor sat saturated at a corner of the action box (tanh pre-activations of 7-9), where
its training has no gradient to leave by. The signal drops once half of the last
COLLAPSE_WINDOW balls return, and the agent acts greedily again, now with data around actions
that work and an actor that can learn.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ttdrake.learning.problem import scale_state
from ttdrake.physics.table import TableGeometry

COLLAPSE_WINDOW = 10  #: balls over which the return rate is watched after the warm-up
COLLAPSE_RETURN_RATE = 0.5  #: below this return rate a run is flagged as collapsed
RECOVERY_POOL = 512  #: latest stored episodes whose returned actions recovery explores around
#: what the progress lines add to their collapse warning when the agent recovers
RECOVERING = "recovering: exploring around the returned actions"

_TABLE = TableGeometry()


def collapsed(returned: list[bool] | np.ndarray, warmup: int) -> bool:
    """Whether, after the warm-up, fewer than half of the last COLLAPSE_WINDOW balls were
    returned (``returned``: one flag per ball so far)."""
    if len(returned) < warmup + COLLAPSE_WINDOW:
        return False
    return float(np.mean(returned[-COLLAPSE_WINDOW:])) < COLLAPSE_RETURN_RATE


def collapse_began(returned: np.ndarray, warmup: int) -> bool:
    """Whether the last ball raised the collapse signal (collapsed now, not before it)."""
    return collapsed(returned, warmup) and not collapsed(returned[:-1], warmup)


def reinitialise(module: nn.Module, seed: int) -> None:
    """Draw every layer's parameters afresh (its ``reset_parameters``) from ``seed``."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        for layer in module.modules():
            if layer is not module and hasattr(layer, "reset_parameters"):
                layer.reset_parameters()


def returned_from_params(params: np.ndarray) -> np.ndarray:
    """Whether each ball of the reward parameters (..., 3): landing x, landing y (m, frame T),
    h, was returned: its landing point on the opponent's half. A ball in the net is stored at
    the net, not beyond it; one that never landed NEVER_LANDED_ERROR (1 m) beyond the goal along
    x_T (``reward.finite_landing``), off the table for any goal beyond x_T = 1.74 m (the shipped
    goals are at 2.0-2.4 m): with a goal nearer the net such a (rare) ball would count here as
    returned."""
    p = np.asarray(params, dtype=float)
    return _TABLE.on_opponent_half(p[..., 0], p[..., 1])


def explore_around_returned(
    agent, hit_state: np.ndarray, goal: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """``agent``'s (an ``AprgAgent``) normalised exploring actions (N, 3) while collapsed: the
    stored action that returned its ball and that the critic rates best for each (s, g), among
    the last RECOVERY_POOL stored, plus N(0, recovery_std); with none returned, a warm-up draw.
    """
    c = agent.config
    pool = min(RECOVERY_POOL, len(agent.buffer))
    ok = torch.as_tensor(agent.stored_returned(pool))
    if not bool(ok.any()):
        return np.asarray(c.warmup_action) + rng.normal(0.0, c.warmup_std, (len(hit_state), 3))
    actions = agent.buffer.tensors()["action"][-pool:][ok]
    s = torch.as_tensor(scale_state(hit_state), dtype=torch.float32)
    g = torch.as_tensor(goal, dtype=torch.float32)
    best = actions[torch.argmin(agent.rate_actions(s, g, actions), 1)].numpy().astype(float)
    return best + rng.normal(0.0, c.recovery_std, best.shape)
