from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import ttdrake.learning  # noqa: F401  (registers the environment id)
from ttdrake.learning.env import ENV_ID, EnvConfig, TableTennisEnv
from ttdrake.learning.problem import action_to_normalised, action_to_physical
from ttdrake.learning.reward import reward


def test_gymnasium_and_sb3_checkers_pass():
    check_env(gym.make(ENV_ID).unwrapped, skip_render_check=True)
    sb3_check_env(TableTennisEnv(), warn=True)


def test_reset_with_a_seed_is_reproducible_and_one_step_terminates():
    env_a, env_b = TableTennisEnv(), TableTennisEnv()
    obs_a, _ = env_a.reset(seed=42)
    obs_b, _ = env_b.reset(seed=42)
    np.testing.assert_array_equal(obs_a, obs_b)
    action = np.array([0.0, 0.8, 0.25], dtype=np.float32)
    _, r_a, term, trunc, info = env_a.step(action)
    _, r_b, *_ = env_b.step(action)
    assert r_a == r_b and term and not trunc
    # The reward is the paper's, in metres, from the reward parameters in info.
    expected = reward(info["landing"], info["height"], info["goal"])
    assert r_a == pytest.approx(float(expected))
    assert info["goal_error"] == pytest.approx(np.linalg.norm(info["goal"] - info["landing"]))
    with pytest.raises(RuntimeError):
        env_a.step(action)  # the episode is over


def test_action_mapping_matches_the_paper_ranges():
    corners = action_to_physical(np.array([[-1, -1, -1], [1, 1, 1]]))
    np.testing.assert_allclose(np.rad2deg(corners[:, :2]), [[-20, -30], [20, 30]])
    np.testing.assert_allclose(corners[:, 2], [0.0, 2.0])
    a = np.array([0.3, -0.7, 0.1])
    np.testing.assert_allclose(action_to_normalised(action_to_physical(a)), a)


def test_robot_noise_changes_outcomes_but_stays_seeded():
    env = TableTennisEnv(EnvConfig(noise="robot"))
    quiet = TableTennisEnv(EnvConfig(noise="none"))
    action = np.array([0.0, 0.8, 0.25], dtype=np.float32)
    outs = []
    for e in (env, quiet, TableTennisEnv(EnvConfig(noise="robot"))):
        e.reset(seed=7)
        outs.append(e.step(action)[4]["landing"])
    assert not np.allclose(outs[0], outs[1])  # the noise acts
    np.testing.assert_array_equal(outs[0], outs[2])  # and is reproducible


def test_bad_configuration_is_rejected():
    with pytest.raises(ValueError, match="unknown scenario"):
        TableTennisEnv(scenario="lob")
    with pytest.raises(ValueError, match="bounce model"):
        TableTennisEnv(bounce="rubber")
    with pytest.raises(ValueError, match="noise profile"):
        TableTennisEnv(noise="loud")
    with pytest.raises(TypeError):
        TableTennisEnv(scenery="serve")
    env = TableTennisEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([np.nan, 0.0, 0.0]))


def _requests(problem, episodes, physical):
    """The requests the executable problem plans: the observed ball, plan_lead_s before the hit."""
    from ttdrake.kinematics.planner import StrokeRequest

    out = []
    for i, state in enumerate(episodes.observed_state):
        t_hit = float(episodes.hit_time[i])
        t_now = t_hit - min(problem.plan_lead_s, t_hit)
        out.append((StrokeRequest(state[:3], state[3:6], physical[i], t_hit), t_now))
    return out


def test_executable_strokes_replace_only_the_rejected_actions():
    """With executable strokes, an action the planner accepts is executed as asked, a rejected
    one is replaced by a feasible one (checked by planning it again), and the outcomes of the
    unchanged strokes are those of the unchecked problem (same noise draws)."""
    from ttdrake.kinematics.robot import Q_READY
    from ttdrake.kinematics.trajectory import JointState
    from ttdrake.learning.env import make_problem

    config = EnvConfig(bounce="realistic", noise="robot", executable=True)
    problem = make_problem(config)
    episodes = problem.sample(np.random.default_rng(13), 8)
    asked = np.array([[0.2, -0.5, s] for s in (1.0, -0.2, 1.0, -0.2, 1.0, 0.9, -0.4, 1.0)])
    res = problem.execute(episodes, asked, np.random.default_rng(3))
    physical = action_to_physical(asked)
    planner, start = problem.planner, JointState(Q_READY)
    changed = 0
    for (request, t_now), executed in zip(
        _requests(problem, episodes, physical), res.executed_action, strict=True
    ):
        direct = planner.plan(request, start, t_now)
        if direct.feasible:
            np.testing.assert_array_equal(executed, request.action)
            continue
        changed += 1
        assert not np.array_equal(executed, request.action)
        again = planner.plan(replace(request, action=executed), start, t_now)
        assert again.feasible and planner.check(again.trajectory) == ""
    assert res.accepted.all() and 2 <= changed < len(asked)
    unchecked = make_problem(replace(config, executable=False))
    base = unchecked.execute(episodes, asked, np.random.default_rng(3))
    same = np.all(res.executed_action == base.executed_action, axis=1)
    np.testing.assert_array_equal(res.landing[same], base.landing[same])
    assert base.accepted.all()


def test_a_ball_with_no_executable_action_is_lost():
    """0.05 s before the hit nothing is feasible: the arm does not strike, and the ball flies on
    undisturbed (a miss: landing where it crosses the table plane behind the robot, h its
    highest point), checked against a free flight integrated here."""
    from ttdrake.learning.env import make_problem
    from ttdrake.physics.flight import rk4_step

    problem = make_problem(EnvConfig(executable=True, plan_lead_s=0.05))
    episodes = problem.sample(np.random.default_rng(2), 2)
    asked = np.array([[0.0, 0.5, 0.6], [-0.3, 0.2, 1.0]])
    res = problem.execute(episodes, asked, np.random.default_rng(0))
    assert not res.accepted.any() and not res.hit.any() and not res.returned.any()
    np.testing.assert_array_equal(res.executed_action, action_to_physical(asked))
    r, params, dt = problem.physics.ball_radius, problem.physics.flight, 1e-3
    for i, state in enumerate(episodes.true_state):
        p, v, w = state[:3], state[3:6], state[6:9]
        z_max = p[2]
        while True:
            p_next, v_next = rk4_step(p, v, w, dt, params)
            if p_next[2] < r:
                f = (p[2] - r) / (p[2] - p_next[2])
                landing = (p + f * (p_next - p))[:2]
                break
            p, v, z_max = p_next, v_next, max(z_max, p_next[2])
        assert landing[0] < -0.2  # behind the hitting plane
        np.testing.assert_allclose(res.landing[i], landing, atol=1e-4)
        assert res.height[i] == pytest.approx(z_max, abs=1e-4)
    np.testing.assert_allclose(res.reward, reward(res.landing, res.height, episodes.goal))


def test_executable_env_passes_the_checkers_and_copies():
    import copy
    import pickle

    env = TableTennisEnv(EnvConfig(executable=True))
    check_env(env, skip_render_check=True)
    env.reset(seed=1)
    _, _, _, _, info = env.step(np.array([0.1, 0.2, 1.0], dtype=np.float32))
    assert info["accepted"] in (True, False)
    assert info["executed_action"][2] <= 2.0
    twin = copy.deepcopy(env)  # the planner (a Drake diagram) is left out and rebuilt
    pickle.dumps(env.problem)
    twin.reset(seed=1)
    env.reset(seed=1)
    a = np.array([0.1, 0.2, 1.0], dtype=np.float32)
    np.testing.assert_array_equal(twin.step(a)[4]["landing"], env.step(a)[4]["landing"])
    with pytest.raises(ValueError, match="plan_lead_s"):
        TableTennisEnv(executable=True, plan_lead_s=0.0)
