"""The lock-up of the learning issue and its fixes: a saturated actor at a corner of the action
box, a post-optimisation that climbs into the critic's false optimum there, and the extra
starts from the stored actions the critic rates best; and the agent's recovery from a collapse
it notices itself (ttdrake.learning.recovery)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from ttdrake.learning.aprg import AprgAgent, AprgConfig
from ttdrake.learning.env import EnvConfig, make_problem
from ttdrake.learning.problem import action_to_normalised
from ttdrake.learning.recovery import returned_from_params


@pytest.fixture(scope="module")
def trained():
    """An agent after 40 serve balls (paper world), and the problem it learnt on."""
    problem = make_problem(EnvConfig(scenario="serve", bounce="paper", noise="none"))
    agent = AprgAgent(AprgConfig(critic_prior=True, seed=3, critic_steps=40, actor_steps=10))
    _learn_on(agent, problem, 0, 40)
    return agent, problem


def _saturate(agent: AprgAgent) -> None:
    """The actor of the lock-up: the corner alpha, beta at their lower bounds, speed at its
    upper one, with tanh pre-activations of 20 (no gradient)."""
    last = agent.actor[-2]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor([-20.0, -20.0, 20.0]))


def _outcome(agent: AprgAgent, problem, seed: int):
    ep = problem.sample(np.random.default_rng((seed, 99)), 8, start_index=100)
    action = agent.act(ep.observed_state, ep.goal, explore=False)
    res = problem.execute(ep, action_to_normalised(action), np.random.default_rng(seed))
    return action, res


def test_extra_starts_escape_a_saturated_actor(trained):
    agent, problem = trained
    stuck = AprgAgent.from_state_dict(agent.state_dict())
    stuck.config = dataclasses.replace(stuck.config, post_opt_starts=0)
    _saturate(stuck)
    action, res = _outcome(stuck, problem, 5)
    # from the corner alone the ascent stays there: balls hit down, none returned
    assert np.all(action[:, 1] < np.deg2rad(-20.0)), np.rad2deg(action[:, 1])
    assert res.returned.mean() < 0.5 and np.mean(res.goal_error) > 1.0

    fixed = AprgAgent.from_state_dict(agent.state_dict())
    assert fixed.config.post_opt_starts == 3
    _saturate(fixed)
    action, res = _outcome(fixed, problem, 5)
    assert res.returned.all() and np.mean(res.goal_error) < 0.3, res.goal_error


def test_starts_change_nothing_where_the_actor_is_best(trained):
    """Where mu(s, g) already has the best end point, the action is the ascent from it (the
    extra starts add candidates, they do not perturb the chosen one)."""
    agent, problem = trained
    ep = problem.sample(np.random.default_rng(7), 6, start_index=200)
    one = AprgAgent.from_state_dict(agent.state_dict())
    one.config = dataclasses.replace(one.config, post_opt_starts=0)
    alone = one.act(ep.observed_state, ep.goal, explore=False)
    multi = agent.act(ep.observed_state, ep.goal, explore=False)
    cost_alone = np.linalg.norm(agent.predict(ep.observed_state, alone)[:, :2] - ep.goal, axis=1)
    cost_multi = np.linalg.norm(agent.predict(ep.observed_state, multi)[:, :2] - ep.goal, axis=1)
    same = np.all(np.isclose(alone, multi), axis=1)
    # each state: the same action, or one the critic rates at least as well (height aside)
    assert np.all(same | (cost_multi <= cost_alone + 0.01)), (cost_alone, cost_multi)
    single = agent.act(ep.observed_state[0], ep.goal[0], explore=False)
    np.testing.assert_allclose(single, multi[0], atol=1e-6)


def _learn_on(agent: AprgAgent, problem, first: int, balls: int) -> list[bool]:
    """Play and learn ``balls`` balls from ball ``first`` on; their returned flags."""
    flags = []
    for i in range(first, first + balls):
        ep = problem.sample(np.random.default_rng((3, i)), 1, start_index=i)
        action = agent.act(ep.observed_state[0], ep.goal[0])
        res = problem.execute(ep, action_to_normalised(action)[None], np.random.default_rng(i))
        agent.observe(
            ep.observed_state[0], ep.goal[0], res.executed_action[0], res.reward_params[0]
        )
        agent.train()
        flags.append(bool(res.returned[0]))
        # the agent reads "returned" from the landing it stored, as the physics decides it
        assert returned_from_params(res.reward_params[0]) == res.returned[0]
    return flags


@pytest.mark.parametrize("recover", [False, True])
def test_the_agent_recovers_from_a_collapse_it_notices(trained, recover):
    """PRG (no post-optimisation) with the lock-up's saturated actor misses every ball for
    good: training cannot move a tanh at 20. With the recovery (the default), the misses raise
    the agent's collapse signal, it explores around its returned actions and redraws its actor,
    and within a few balls it returns them again, greedily too."""
    agent, problem = trained
    prg = AprgAgent.from_state_dict(agent.state_dict())
    prg.config = dataclasses.replace(prg.config, post_opt_steps=0, recover=recover)
    assert AprgConfig().recover
    _saturate(prg)
    flags = _learn_on(prg, problem, 40, 30)
    action, res = _outcome(prg, problem, 5)
    if not recover:
        assert not any(flags) and prg.recovering
        assert not res.returned.any() and np.mean(res.goal_error) > 1.0
        return
    assert not any(flags[:5])  # the misses before the signal rises (5 of the last 10 ...)
    assert np.mean(flags[-20:]) >= 0.9, flags
    assert not prg.recovering
    assert res.returned.all() and np.mean(res.goal_error) < 0.1, res.goal_error
    assert float(prg.actor[-2].bias.detach().abs().max()) < 5.0  # the saturated actor was redrawn
    assert 40 < prg.actor_redrawn_at <= 50  # once, on the ball that raised the signal
