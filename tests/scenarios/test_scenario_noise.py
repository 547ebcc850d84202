"""Noise profiles, the executed racket, and the fixed-action spreads they produce."""

from __future__ import annotations

import numpy as np
import pytest

from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.racket import racket_state_at_hit
from ttdrake.physics.stroke import stroke_outcome, stroke_outcome_from_action
from ttdrake.scenarios import make_scenario
from ttdrake.scenarios.noise import (
    ROBOT,
    NoiseProfile,
    apply_estimation_noise,
    apply_execution_noise,
    executed_racket_state,
    noise_profile,
    noisy_stroke_outcome,
)
from ttdrake.scenarios.spread import (
    action_grid,
    find_fixed_action,
    fixed_action_spread,
    hitting_position_spread,
    landing_spread,
    speed_deviation,
)

R = PhysicsConfig().ball_radius
# The fixed action benchmarks/system_noise.py's grid search finds on machine_fixed (seed 2021):
# alpha 0, beta 25 deg, 1.0 m/s; it returns every ball, mean landing 36 mm from the goal.
MACHINE_ACTION = np.array([0.0, np.deg2rad(25.0), 1.0])


def test_profiles() -> None:
    assert noise_profile("none").is_zero and not ROBOT.is_zero
    assert noise_profile("robot") == ROBOT
    assert noise_profile("robot", angle_std=0.0).angle_std == 0.0
    with pytest.raises(ValueError, match="unknown noise profile"):
        noise_profile("loud")
    with pytest.raises(ValueError, match="angle_sd: unknown field of NoiseProfile; did you mean"):
        noise_profile("robot", angle_sd=0.1)
    with pytest.raises(ValueError, match="noise profile 'robot': speed_std: .*>= 0"):
        noise_profile("robot", speed_std=-1.0)
    # a copy: changing it leaves the shared profile alone
    copy = noise_profile("robot")
    copy.angle_std = 0.0
    assert ROBOT.angle_std > 0.0
    with pytest.raises(ValueError, match=">= 0"):
        NoiseProfile(speed_std=-0.1)


def test_estimation_noise_has_the_profiles_std() -> None:
    state = np.tile([-0.2, 0.1, 0.3, -4.0, 0.2, 0.5, 10.0, -20.0, 5.0], (20000, 1))
    rng = np.random.default_rng(0)
    assert np.array_equal(apply_estimation_noise(state, NoiseProfile(), rng), state)
    prof = NoiseProfile(position_std=0.004, velocity_std=0.05, spin_std=8.0)
    err = apply_estimation_noise(state, prof, rng) - state
    np.testing.assert_allclose(err.mean(axis=0), 0.0, atol=3 * 8.0 / np.sqrt(20000))
    np.testing.assert_allclose(err.std(axis=0), np.repeat([0.004, 0.05, 8.0], 3), rtol=0.03)


def test_execution_noise_has_the_profiles_std() -> None:
    action = np.tile([0.1, 0.3, 1.2], (20000, 1))
    prof = NoiseProfile(angle_std=0.02, speed_std=0.04)
    err = apply_execution_noise(action, prof, np.random.default_rng(1)) - action
    np.testing.assert_allclose(err.std(axis=0), [0.02, 0.02, 0.04], rtol=0.03)


def test_noise_free_execution_is_the_planned_racket() -> None:
    balls = make_scenario("machine_fixed").sample(np.random.default_rng(0), 50)
    action = np.tile(MACHINE_ACTION, (50, 1))
    got = executed_racket_state(balls.hit_state, action, NoiseProfile(), None, R)
    want = racket_state_at_hit(balls.hit_state[:, :3], balls.hit_state[:, 3:6], action, R)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, atol=1e-15)
    free = stroke_outcome_from_action(balls.hit_state, action, 2.4)
    noisy, observed = noisy_stroke_outcome(
        balls.hit_state, MACHINE_ACTION, 2.4, PhysicsConfig(), NoiseProfile(), None
    )
    np.testing.assert_array_equal(observed, balls.hit_state)
    np.testing.assert_allclose(noisy.landing_point, free.landing_point, atol=1e-12)


def test_executed_blade_never_starts_inside_the_ball() -> None:
    balls = make_scenario("machine_fixed").sample(np.random.default_rng(0), 400)
    prof = NoiseProfile(position_std=0.01, racket_normal_std=0.01, racket_inplane_std=0.01)
    rng = np.random.default_rng(2)
    observed = apply_estimation_noise(balls.hit_state, prof, rng)
    p_TR, R_TR, v_TR = executed_racket_state(
        balls.hit_state, MACHINE_ACTION, prof, rng, R, observed_state=observed
    )
    gap = np.einsum("ni,ni->n", balls.hit_state[:, :3] - p_TR, R_TR[:, :, 0]) - R
    assert (gap >= -1e-12).all() and (gap > 1e-4).mean() > 0.3
    out = stroke_outcome(balls.hit_state, p_TR, R_TR, v_TR, 2.4)
    assert out.hit.mean() > 0.99  # mm-level offsets never leave the 150 x 160 mm blade


def test_robot_profile_reproduces_the_papers_landing_floor_on_machine_fixed() -> None:
    # Paper: 123.9 mm; calibrated as the mean over 20 seeded batches; one batch within 15 %.
    scenario = make_scenario("machine_fixed")
    balls = scenario.sample(np.random.default_rng(7), 200)
    out, _ = noisy_stroke_outcome(
        balls.hit_state,
        MACHINE_ACTION,
        balls.goal[:, 0],
        scenario.physics,
        ROBOT,
        np.random.default_rng(8),
    )
    spread = landing_spread(out)
    assert abs(spread - 0.124) < 0.15 * 0.124, spread
    assert out.returned.mean() > 0.95
    free = stroke_outcome_from_action(
        balls.hit_state, np.tile(MACHINE_ACTION, (200, 1)), balls.goal[:, 0]
    )
    assert landing_spread(free) < spread - 0.015  # the robot's noise adds to the machine's
    # The machine's own variation: the paper's incoming figures (46.6 mm, 0.92 m/s).
    # The largest speed deviation is a noisy statistic: averaged over five batches of 200.
    assert abs(hitting_position_spread(balls.hit_state) - 0.0466) < 0.15 * 0.0466
    batches = [scenario.sample(np.random.default_rng(20 + k), 200) for k in range(5)]
    deviation = np.mean([speed_deviation(b.hit_state) for b in batches])
    assert abs(deviation - 0.92) < 0.1 * 0.92, deviation


def test_noise_free_serve_fixed_action_spread_is_at_least_120_mm() -> None:
    scenario = make_scenario("serve")
    rng = np.random.default_rng(2021)
    search = find_fixed_action(scenario.sample(rng, 200), scenario.physics, action_grid((5, 7, 9)))
    assert search.return_rate > 0.8  # a sensible action, not one that sprays balls off the table
    spread = fixed_action_spread(scenario, search.action, 500, rng)
    assert spread >= 0.120, spread


def test_fixed_action_spread_finds_its_own_action() -> None:
    scenario = make_scenario("machine_fixed")
    grid = action_grid((3, 13, 5))  # contains MACHINE_ACTION (alpha 0, beta 25 deg, 1.0 m/s)
    assert np.isclose(grid, MACHINE_ACTION).all(axis=1).any()
    a = fixed_action_spread(scenario, None, 200, np.random.default_rng(4), grid=grid)
    b = fixed_action_spread(scenario, MACHINE_ACTION, 200, np.random.default_rng(4))
    # The search draws its 200 balls first, then both spreads are the machine's own floor
    # (about 96 mm without robot noise, benchmarks/results/system_noise.json).
    assert 0.07 < a < 0.13 and 0.07 < b < 0.13
