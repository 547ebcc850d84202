import dataclasses

import numpy as np
import pytest
import torch

from ttdrake.learning.aprg import AprgAgent, AprgConfig, predicted_reward
from ttdrake.learning.loop import run_learning
from ttdrake.learning.problem import OneStepProblem, action_to_normalised
from ttdrake.scenarios import make_scenario

torch.set_num_threads(1)


def learn_serve(config: AprgConfig, seed: int) -> np.ndarray:
    problem = OneStepProblem(make_scenario("serve"))
    hist = run_learning(problem, AprgAgent(config), episodes=200, seed=seed)
    assert np.mean(hist.returned[150:]) > 0.95
    return np.asarray(hist.goal_error)


def test_aprg_with_the_paper_critic_learns_the_noise_free_serve():
    # The bar: below 60 mm mean goal error over episodes 151-200 for a fixed seed.
    err = learn_serve(AprgConfig(seed=0), seed=1000)
    assert err[150:].mean() < 0.060, err[150:].mean()
    assert err[150:].mean() < 0.2 * err[:30].mean()  # far better than the warm-up


def test_aprg_with_the_model_prior_critic_is_accurate():
    # The model-driven critic (drag-free elastic-return features): well under 20 mm.
    err = learn_serve(AprgConfig(seed=3, critic_prior=True), seed=11)
    assert err[150:].mean() < 0.020, err[150:].mean()


def test_critic_fits_a_known_function():
    # Reward parameters that are a smooth known function of (state, action).
    rng = np.random.default_rng(0)
    agent = AprgAgent(AprgConfig(seed=1, critic_steps=2000, actor_steps=0))
    n = 400
    s = np.zeros((n, 9))
    s[:, 0] = -0.2
    s[:, 1] = rng.uniform(-0.4, 0.4, n)
    s[:, 2] = rng.uniform(0.1, 0.4, n)
    s[:, 3] = rng.uniform(-5.5, -2.5, n)
    a_n = rng.uniform(-1, 1, (n, 3))
    from ttdrake.learning.problem import action_to_physical

    a = action_to_physical(a_n)
    params = np.column_stack(
        [
            2.2 + 0.3 * a_n[:, 2] + 0.2 * a_n[:, 1] ** 2,
            0.5 * np.sin(a_n[:, 0]) + s[:, 1],
            0.2 + 0.1 * a_n[:, 1],
        ]
    )
    goals = np.tile([2.2, 0.0], (n, 1))
    agent.observe(s[:300], goals[:300], a[:300], params[:300])
    agent.train()
    pred = agent.predict(s[300:], a[300:])
    rmse = np.sqrt(((pred - params[300:]) ** 2).mean(axis=0))
    assert np.all(rmse < 0.02), rmse  # held-out error under 2 cm on every parameter


def test_post_optimisation_raises_the_predicted_reward():
    problem = OneStepProblem(make_scenario("serve"))
    agent = AprgAgent(AprgConfig(seed=2, warmup=30))
    rng = np.random.default_rng(5)
    ep = problem.sample(rng, 40)
    a = np.array([agent.act(ep.observed_state[i], ep.goal[i]) for i in range(40)])
    res = problem.execute(ep, action_to_normalised(a), rng)
    agent.observe(ep.observed_state, ep.goal, a, res.reward_params)
    for _ in range(3):
        agent.train()
    test = problem.sample(rng, 20, start_index=40)
    from ttdrake.learning.problem import scale_goal, scale_state

    s = torch.as_tensor(scale_state(test.observed_state), dtype=torch.float32)
    g = torch.as_tensor(test.goal, dtype=torch.float32)
    with torch.no_grad():
        a0 = agent.actor(
            torch.cat([s, torch.as_tensor(scale_goal(test.goal), dtype=torch.float32)], -1)
        )
        r0 = predicted_reward(agent.critic(torch.cat([s, a0], -1)), g)
    a1 = torch.as_tensor(agent.post_optimise(s, g, a0), dtype=torch.float32)
    with torch.no_grad():
        r1 = predicted_reward(agent.critic(torch.cat([s, a1], -1)), g)
    assert torch.all(r1 >= r0 - 1e-6)
    assert (r1 - r0).mean() > 1e-4
    assert torch.all(a1.abs() <= 1.0)

    # The trust region: every component within post_opt_radius of mu(s, g), still no worse.
    agent.config = dataclasses.replace(agent.config, post_opt_radius=0.02)
    a2 = torch.as_tensor(agent.post_optimise(s, g, a0), dtype=torch.float32)
    with torch.no_grad():
        r2 = predicted_reward(agent.critic(torch.cat([s, a2], -1)), g)
    assert (a1 - a0).abs().max() > 0.05  # unconstrained, the step is larger than the region
    assert torch.all((a2 - a0).abs() <= 0.02 + 1e-6)
    assert torch.all(r2 >= r0 - 1e-6)


def test_same_seed_same_run_and_save_load_round_trip(tmp_path):
    cfg = AprgConfig(seed=4, critic_steps=10, actor_steps=5, warmup=5)
    problem = OneStepProblem(make_scenario("serve"))
    h1 = run_learning(problem, AprgAgent(cfg), episodes=12, seed=7)
    agent = AprgAgent(cfg)
    h2 = run_learning(problem, agent, episodes=12, seed=7)
    assert h1.goal_error == h2.goal_error and h1.action == h2.action
    path = tmp_path / "agent.pt"
    agent.save(path)
    loaded = AprgAgent.load(path)
    s = np.array([-0.2, 0.1, 0.25, -4.0, 0.2, 0.5, 0.0, 10.0, 0.0])
    g = np.array([2.0, 0.0])
    np.testing.assert_array_equal(agent.act(s, g, explore=False), loaded.act(s, g, explore=False))
    assert len(loaded.buffer) == 12 and loaded.episodes_seen == 12
    (tmp_path / "junk.pt").write_bytes(b"not an agent")
    with pytest.raises(ValueError, match="not a"):
        AprgAgent.load(tmp_path / "junk.pt")


def test_bad_inputs_are_rejected():
    agent = AprgAgent(AprgConfig(seed=0))
    with pytest.raises(ValueError, match="non-finite"):
        agent.act(np.full(9, np.nan), np.zeros(2))
    with pytest.raises(ValueError, match=r"\(N, 9\)"):
        agent.act(np.zeros(8), np.zeros(2))
    with pytest.raises(ValueError, match="non-finite"):
        agent.observe(np.zeros(9), np.zeros(2), np.zeros(3), np.array([np.inf, 0, 0]))
    with pytest.raises(ValueError, match="warmup_action"):
        AprgConfig(warmup_action=(0.0, 2.0, 0.0))
