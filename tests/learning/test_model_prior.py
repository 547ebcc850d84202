"""The full-model prior of the critic (ttdrake.learning.model_prior) and the mismatched world
(ttdrake.learning.worlds): the model is the engine, its gradient is right, its fit recovers
constants the model can represent, and an agent on it learns a world that differs from it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from ttdrake.learning.aprg import AprgAgent, AprgConfig
from ttdrake.learning.critic_terms import prior_features_from, prior_state_terms
from ttdrake.learning.env import EnvConfig, make_problem
from ttdrake.learning.loop import run_learning
from ttdrake.learning.model_prior import ModelPrior, PriorFunction
from ttdrake.learning.problem import (
    STATE_CENTRE,
    STATE_SCALE,
    OneStepProblem,
    action_to_physical,
    scale_state,
)
from ttdrake.learning.worlds import MISMATCHED, WorldMismatch
from ttdrake.physics.bounce import PAPER
from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.flight import FlightParams


def _episodes(n: int, seed: int, bounce: str = "paper", mismatch: str = "none"):
    problem = make_problem(EnvConfig(scenario="serve", bounce=bounce, mismatch=mismatch))
    return problem, problem.sample(np.random.default_rng(seed), n)


def _actions(n: int, seed: int) -> np.ndarray:
    """Normalised actions around the serve's returning ones."""
    rng = np.random.default_rng(seed)
    return np.clip(rng.normal([0.0, 0.5, 0.3], 0.25, (n, 3)), -1.0, 1.0)


def test_the_model_at_nominal_constants_is_the_world_of_the_library():
    problem, ep = _episodes(60, 1)
    a = _actions(60, 2)
    world = problem.execute(ep, a, np.random.default_rng(0)).reward_params
    model, _ = ModelPrior("paper").outcome(ep.observed_state, action_to_physical(a), ep.goal[:, 0])
    # the same engine at 5 ms steps instead of 1 ms (contacts located inside the step)
    np.testing.assert_allclose(model, world, rtol=0, atol=1e-6)


def test_the_gradient_is_the_drag_free_closed_form_in_a_drag_free_world():
    """Drag and Magnus off, elastic racket: the landing is the ballistic one of
    ``critic_terms.prior_features`` (an independent closed form), value and Jacobian."""
    model = ModelPrior("paper")
    model.physics = lambda theta=None: PhysicsConfig(
        flight=FlightParams(k_drag=0.0, k_magnus=0.0), bounce=PAPER, step=5e-3
    )
    _, ep = _episodes(40, 3)
    a = torch.tensor(_actions(40, 4), dtype=torch.float64, requires_grad=True)
    state = ep.observed_state
    out = PriorFunction.apply(a, state, ep.goal[:, 0], model)
    s = torch.tensor(scale_state(state), dtype=torch.float64)
    b = a.detach().clone().requires_grad_(True)
    ref = prior_features_from(prior_state_terms(s), b)[:, 3:5]  # (landing - (2.2, 0)) / 0.5
    assert np.allclose(state, s.numpy() * STATE_SCALE + STATE_CENTRE)
    # the closed form knows no net: compare the balls that clear it
    _, kind = model.outcome(state, action_to_physical(a.detach().numpy()), ep.goal[:, 0])
    clear = kind == 0
    assert clear.sum() >= 30
    np.testing.assert_allclose(
        out[clear, :2].detach().numpy(), ref[clear].detach().numpy(), atol=1e-5
    )
    for j in range(2):  # the landing's x and y, row by row
        (g,) = torch.autograd.grad(out[:, j].sum(), a, retain_graph=True)
        (g_ref,) = torch.autograd.grad(ref[:, j].sum(), b, retain_graph=True)
        np.testing.assert_allclose(g[clear].numpy(), g_ref[clear].numpy(), rtol=1e-4, atol=1e-4)


def test_the_fit_recovers_constants_the_model_can_represent():
    truth = np.array([0.9, 0.3, np.deg2rad(-0.5), np.deg2rad(1.0), 0.0, 0.008, 0.006])
    _, ep = _episodes(150, 5)
    u = action_to_physical(_actions(150, 6))
    data, _ = ModelPrior("paper").outcome(ep.observed_state, u, ep.goal[:, 0], truth)
    model = ModelPrior("paper")
    theta = model.fit(ep.observed_state, u, ep.goal[:, 0], data)
    assert abs(theta[0] - truth[0]) < 0.01  # restitution
    assert abs(theta[3] - truth[3]) < np.deg2rad(0.1)  # the mount's pitch
    assert abs(theta[2] - truth[2]) < np.deg2rad(0.2)  # and yaw
    pred, _ = model.outcome(ep.observed_state, u, ep.goal[:, 0])
    assert np.median(np.linalg.norm(pred[:, :2] - data[:, :2], axis=1)) < 2e-3  # m


def test_a_world_without_mismatch_is_the_nominal_world():
    problem, ep = _episodes(30, 7)
    same = dataclasses.replace(problem, world=WorldMismatch())
    ep2 = same.sample(np.random.default_rng(7), 30)
    np.testing.assert_array_equal(ep2.observed_state, ep.observed_state)
    a = _actions(30, 8)
    np.testing.assert_allclose(
        same.execute(ep2, a, np.random.default_rng(0)).reward_params,
        problem.execute(ep, a, np.random.default_rng(0)).reward_params,
        rtol=0,
        atol=1e-12,
    )


def test_the_mismatched_world_biases_the_observation_and_turns_the_racket():
    problem, ep = _episodes(30, 9, mismatch="mismatched")
    bias = ep.observed_state - ep.true_state
    np.testing.assert_allclose(bias[:, :3], np.tile(MISMATCHED.offset, (30, 1)), atol=1e-12)
    assert np.all(bias[:, 3:] == 0.0)
    # Only the mount's error: the world's stroke is the nominal one turned by it.
    mount = WorldMismatch(mount_beta=MISMATCHED.mount_beta)
    nominal = OneStepProblem(problem.scenario, physics=PhysicsConfig(), world=None)
    turned = OneStepProblem(problem.scenario, physics=PhysicsConfig(), world=mount)
    a = _actions(30, 10)
    a[:, 1] = np.minimum(a[:, 1], 0.9)  # the turned pitch stays in the box (no clipping)
    shifted = a.copy()
    shifted[:, 1] += MISMATCHED.mount_beta / np.deg2rad(30.0)  # beta's normalised unit
    got = turned.execute(ep, a, np.random.default_rng(0))
    want = nominal.execute(ep, shifted, np.random.default_rng(0))
    clear = ~want.net  # where a ball meets the net's edge, round-off moves the contact
    assert clear.sum() >= 20
    np.testing.assert_allclose(got.reward_params[clear], want.reward_params[clear], atol=1e-9)
    np.testing.assert_array_equal(got.net, want.net)


def test_an_agent_on_the_model_learns_a_mismatched_world_in_a_few_balls():
    """The paper's bounces with the mismatch (racket e 0.9, friction 0.3, mount 1 deg off, the
    camera 10 mm off, drag +15 %, Magnus -15 %, the table 5 mm up): from its first balls the
    agent acts on the nominal model and refits it; the paper's critic is still warming up."""
    problem = make_problem(EnvConfig(scenario="serve", bounce="paper", mismatch="mismatched"))
    model = AprgAgent(
        AprgConfig(critic_model="paper", warmup=0, post_opt_radius=2.0, critic_steps=20, seed=3)
    )
    paper = AprgAgent(AprgConfig(seed=3))
    errors = {}
    for name, agent in (("model", model), ("paper", paper)):
        hist = run_learning(problem, agent, 25, seed=1003)
        errors[name] = 1e3 * np.mean(hist.goal_error[10:])  # mm, balls 11-25
    assert errors["model"] < 30.0
    assert errors["paper"] > 3.0 * errors["model"]
    assert abs(model.model.theta[0] - 0.9) < 0.1  # the racket's restitution, from 25 balls


def test_the_fitted_model_travels_with_the_agent_state():
    problem = make_problem(EnvConfig(scenario="serve", bounce="paper", mismatch="mismatched"))
    config = AprgConfig(critic_model="paper", warmup=0, post_opt_radius=2.0, critic_steps=5,
                        actor_steps=3, model_fit_every=2, seed=4)  # fmt: skip
    whole = AprgAgent(config)
    run_learning(problem, whole, 8, seed=1004)
    first = AprgAgent(config)
    run_learning(problem, first, 6, seed=1004)
    resumed = AprgAgent.from_state_dict(first.state_dict())
    np.testing.assert_array_equal(resumed.model.theta, first.model.theta)
    assert not np.array_equal(first.model.theta, first.model.theta0)
    for i in (6, 7):
        from ttdrake.learning.loop import play_episode

        play_episode(problem, resumed, 1004, i)
    np.testing.assert_array_equal(resumed.model.theta, whole.model.theta)
    np.testing.assert_array_equal(
        resumed.buffer.arrays()["action"], whole.buffer.arrays()["action"]
    )


def test_bad_names_are_clear_errors():
    with pytest.raises(ValueError, match="critic_model"):
        AprgConfig(critic_model="elastic")
    with pytest.raises(ValueError, match="unknown world"):
        EnvConfig(mismatch="moon")
