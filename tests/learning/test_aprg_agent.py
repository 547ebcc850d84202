import dataclasses

import numpy as np
import pytest
import torch

from ttdrake.learning.aprg import (
    PARAM_CENTRE,
    PARAM_SCALE,
    AprgAgent,
    AprgConfig,
    predicted_reward,
    prior_features,
)
from ttdrake.learning.loop import run_learning
from ttdrake.learning.problem import (
    ACTION_HIGH,
    ACTION_LOW,
    STATE_CENTRE,
    STATE_SCALE,
    OneStepProblem,
    action_to_normalised,
    scale_goal,
    scale_state,
)
from ttdrake.learning.reward import HEIGHT_WEIGHT
from ttdrake.physics.table import BALL_RADIUS
from ttdrake.scenarios import make_scenario

torch.set_num_threads(1)


def learn_serve(config: AprgConfig, seed: int) -> np.ndarray:
    problem = OneStepProblem(make_scenario("serve"))
    hist = run_learning(problem, AprgAgent(config), episodes=200, seed=seed)
    assert np.mean(hist.returned[150:]) > 0.95
    return np.asarray(hist.goal_error)


# The two 200-ball runs below, (agent config, ball seed). Each is deterministic for its seeds on
# one torch thread, so they run side by side in two processes (one per core) the first time
# either test asks; the suite spends one run's time on both.
SERVE_RUNS = {
    "paper_critic": (AprgConfig(seed=0), 1000),
    "model_prior": (AprgConfig(seed=3, critic_prior=True), 11),
}


@pytest.fixture(scope="module")
def serve_runs() -> dict[str, np.ndarray]:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {k: pool.submit(learn_serve, *run) for k, run in SERVE_RUNS.items()}
        return {k: f.result() for k, f in futures.items()}


def test_aprg_with_the_paper_critic_learns_the_noise_free_serve(serve_runs):
    # The bar: below 60 mm mean goal error over episodes 151-200 for a fixed seed.
    err = serve_runs["paper_critic"]
    assert err[150:].mean() < 0.060, err[150:].mean()
    assert err[150:].mean() < 0.2 * err[:30].mean()  # far better than the warm-up


def test_aprg_with_the_model_prior_critic_is_accurate(serve_runs):
    # The model-driven critic (drag-free elastic-return features): well under 20 mm.
    err = serve_runs["model_prior"]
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
    agent.observe(ep.observed_state, ep.goal, a, res.reward_params)  # 60 > warm-up: act() is APRG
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


# ---- the post-optimisation against the implementation it replaced ------------------------------
# The reference is the code as it stood before act() was made faster (torch.optim.Adam,
# backward(), requires_grad toggled on the critic, prior features and reward with constants
# converted per call); the library must give the same actions.


def _ref_prior_features(s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    x = s * torch.as_tensor(STATE_SCALE, dtype=s.dtype) + torch.as_tensor(
        STATE_CENTRE, dtype=s.dtype
    )
    p, v = x[..., 0:3], x[..., 3:6]
    lo = torch.as_tensor(ACTION_LOW, dtype=a.dtype)
    hi = torch.as_tensor(ACTION_HIGH, dtype=a.dtype)
    u = lo + 0.5 * (a + 1.0) * (hi - lo)
    alpha, beta, speed = u[..., 0], u[..., 1], u[..., 2]
    n = torch.stack(
        [torch.cos(beta) * torch.cos(alpha), torch.cos(beta) * torch.sin(alpha), torch.sin(beta)],
        -1,
    )
    v_r = torch.stack([speed, torch.zeros_like(speed), torch.zeros_like(speed)], -1)
    v_out = v + 2.0 * ((v_r - v) * n).sum(-1, keepdim=True) * n
    height = torch.clamp(p[..., 2] - BALL_RADIUS, min=0.0)
    vz = v_out[..., 2]
    t_land = (vz + torch.sqrt(vz**2 + 2.0 * 9.81 * height + 1e-6)) / 9.81
    land = p[..., :2] + v_out[..., :2] * t_land.unsqueeze(-1)
    feats = torch.cat([v_out / 5.0, (land - torch.tensor([2.2, 0.0])) / 0.5], -1)
    return torch.clamp(feats, -5.0, 5.0)


def _ref_predicted_reward(params_scaled: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    scale = torch.as_tensor(PARAM_SCALE, dtype=params_scaled.dtype)
    p = params_scaled * scale + torch.as_tensor(PARAM_CENTRE, dtype=params_scaled.dtype)
    dist = torch.sqrt(((goal - p[..., :2]) ** 2).sum(-1) + 1e-8)
    return -dist - HEIGHT_WEIGHT * p[..., 2]


def _ref_q(agent: AprgAgent, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    x = torch.cat([s, a, _ref_prior_features(s, a)] if agent.config.critic_prior else [s, a], -1)
    critic = agent.critic
    h = x.unsqueeze(0).expand(critic.weights[0].shape[0], *x.shape)
    for i, (w, b) in enumerate(zip(critic.weights, critic.biases, strict=True)):
        h = torch.baddbmm(b, h, w)
        if i < len(critic.weights) - 1:
            h = torch.nn.functional.silu(h)
    return h.mean(0)


def _ref_post_optimise(agent: AprgAgent, s, g, a0) -> np.ndarray:
    r_max = agent.config.post_opt_radius
    lo = torch.clamp(a0 - r_max, min=-1.0)
    hi = torch.clamp(a0 + r_max, max=1.0)
    a = a0.clone().requires_grad_(True)
    opt = torch.optim.Adam([a], lr=agent.config.post_opt_lr)
    for p in agent.critic.parameters():
        p.requires_grad_(False)
    try:
        best_a = a0.clone()
        with torch.no_grad():
            best_r = _ref_predicted_reward(_ref_q(agent, s, a0), g)
        for _ in range(agent.config.post_opt_steps):
            r = _ref_predicted_reward(_ref_q(agent, s, a), g)
            with torch.no_grad():
                better = r > best_r
                best_r = torch.where(better, r, best_r)
                best_a[better] = a[better]
            opt.zero_grad()
            (-r.sum()).backward()
            opt.step()
            with torch.no_grad():
                a.copy_(torch.minimum(torch.maximum(a, lo), hi))
        with torch.no_grad():
            r = _ref_predicted_reward(_ref_q(agent, s, a), g)
            better = r > best_r
            best_a[better] = a[better]
    finally:
        for p in agent.critic.parameters():
            p.requires_grad_(True)
    return best_a.numpy().astype(float)


def _ref_policy_action(agent: AprgAgent, hit_state: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Normalised actions (N, 3) for hitting states (N, 9) and goals (N, 2)."""
    s = torch.as_tensor(scale_state(hit_state), dtype=torch.float32)
    g_scaled = torch.as_tensor(scale_goal(goal), dtype=torch.float32)
    with torch.no_grad():
        a0 = agent.actor(torch.cat([s, g_scaled], dim=-1))
    return _ref_post_optimise(agent, s, torch.as_tensor(goal, dtype=torch.float32), a0)


def _tuned_agent_and_tests(critic_prior: bool, ensemble: int, n_test: int):
    """The tuned APRG configuration, trained a little on warm-up draws of the serve scenario (so
    the critic is not its initialisation), and hitting states with goals it has not seen."""
    from ttdrake.learning.tuned import aprg_config, tuned_config

    cfg = aprg_config("aprg", tuned_config("aprg"), seed=5)
    cfg = dataclasses.replace(cfg, critic_prior=critic_prior, ensemble=ensemble)
    problem = OneStepProblem(make_scenario("serve"))
    rng = np.random.default_rng(8)
    agent = AprgAgent(cfg)
    ep = problem.sample(rng, 60)
    a = agent.act(ep.observed_state, ep.goal)  # warm-up draws
    res = problem.execute(ep, action_to_normalised(a), rng)
    agent.observe(ep.observed_state, ep.goal, a, res.reward_params)  # 60 > warm-up: act() is APRG
    for _ in range(3):
        agent.train()
    test = problem.sample(rng, n_test, start_index=60)
    goals = np.column_stack([rng.uniform(1.7, 2.7, n_test), rng.uniform(-0.6, 0.6, n_test)])
    return agent, problem, rng, test.observed_state, goals


@pytest.mark.parametrize(
    ("critic_prior", "ensemble"), [(False, 1), (True, 1), (False, 3), (True, 3)]
)
def test_act_gives_the_actions_of_the_reference_post_optimisation(critic_prior, ensemble):
    """The paper's ascent from mu(s, g) alone (no extra starts: tests/learning/
    test_post_opt_starts.py covers those) against the reference written with torch.optim."""
    agent, problem, rng, states, goals = _tuned_agent_and_tests(critic_prior, ensemble, 300)
    agent.config = dataclasses.replace(agent.config, post_opt_starts=0)
    ref = _ref_policy_action(agent, states, goals)
    got = action_to_normalised(agent.act(states, goals, explore=False))  # all 300 at once
    assert np.abs(got - ref).max() < 1e-5, np.abs(got - ref).max()
    # One state per call, as in the closed loop (other kernels run on one row than on 300).
    idx = np.arange(0, 300, 5)
    one = [_ref_policy_action(agent, states[i : i + 1], goals[i : i + 1])[0] for i in idx]
    got1 = [action_to_normalised(agent.act(states[i], goals[i], explore=False)) for i in idx]
    assert np.abs(np.array(got1) - np.array(one)).max() < 1e-5
    # Not vacuous: the post-optimisation moves most actions away from mu(s, g).
    x = np.hstack([scale_state(states), scale_goal(goals)])
    with torch.no_grad():
        mu = agent.actor(torch.as_tensor(x, dtype=torch.float32)).numpy()
    assert np.mean(np.abs(ref - mu).max(axis=1) > 1e-3) > 0.5

    # After more training and after a weight swap, act() uses the new weights.
    ep = problem.sample(rng, 20, start_index=400)
    a = agent.act(ep.observed_state, ep.goal, explore=False)
    res = problem.execute(ep, action_to_normalised(a), rng)
    agent.observe(ep.observed_state, ep.goal, a, res.reward_params)
    agent.train()
    ref2 = _ref_policy_action(agent, states[:50], goals[:50])
    assert np.abs(ref2 - ref[:50]).max() > 1e-3  # the weights did change
    got2 = action_to_normalised(agent.act(states[:50], goals[:50], explore=False))
    assert np.abs(got2 - ref2).max() < 1e-5
    other = AprgAgent(dataclasses.replace(agent.config, seed=99))
    other.load_weights_from(agent)
    np.testing.assert_array_equal(
        other.act(states[:50], goals[:50], explore=False),
        agent.act(states[:50], goals[:50], explore=False),
    )


def test_prior_features_and_reward_match_the_reference_formulas():
    rng = np.random.default_rng(3)
    s = torch.as_tensor(rng.normal(0.0, 1.0, (200, 9)), dtype=torch.float32)
    a = torch.as_tensor(rng.uniform(-1.0, 1.0, (200, 3)), dtype=torch.float32)
    leaf, leaf_ref = a.clone().requires_grad_(True), a.clone().requires_grad_(True)
    out, out_ref = prior_features(s, leaf), _ref_prior_features(s, leaf_ref)
    w = torch.linspace(-1.0, 1.0, out.numel()).reshape(out.shape)
    (grad,) = torch.autograd.grad(out, leaf, w)
    (grad_ref,) = torch.autograd.grad(out_ref, leaf_ref, w)
    assert (out - out_ref).abs().max() < 1e-6 and (grad - grad_ref).abs().max() < 1e-5
    assert (out_ref.abs() == 5.0).any()  # the clipping is exercised too
    q = torch.as_tensor(rng.normal(0.0, 1.0, (200, 3)), dtype=torch.float32)
    goal = torch.as_tensor(rng.uniform(1.5, 2.5, (200, 2)), dtype=torch.float32)
    assert (predicted_reward(q, goal) - _ref_predicted_reward(q, goal)).abs().max() < 1e-6


def test_act_leaves_the_critic_as_it_was_and_runs_under_no_grad():
    agent, _, _, states, goals = _tuned_agent_and_tests(True, 1, 20)
    params = list(agent.critic.parameters())
    before = [(p.detach().clone(), p.grad.clone()) for p in params]  # grads: train()'s last
    a = agent.act(states, goals, explore=False)
    with torch.no_grad():  # e.g. a caller's evaluation loop
        np.testing.assert_array_equal(agent.act(states, goals, explore=False), a)
    assert all(p.requires_grad for p in params)
    for p, (value, grad) in zip(params, before, strict=True):
        assert torch.equal(p, value) and torch.equal(p.grad, grad)
