"""make_scenario: names, overrides, and the errors for unknown ones."""

from __future__ import annotations

import numpy as np
import pytest

from ttdrake.physics.bounce import REALISTIC
from ttdrake.scenarios import SCENARIO_NAMES, default_config, make_scenario
from ttdrake.scenarios.legality import HitWindow


def test_every_name_builds_its_scenario_and_has_a_shipped_file() -> None:
    from ttdrake.config.scenario import scenario_file

    for name in SCENARIO_NAMES:
        assert make_scenario(name) is not None  # the registry's factory and builder agree
        assert scenario_file(name).is_file()
    with pytest.raises(ValueError, match="unknown scenario 'serv'; known: serve, serve_i_play"):
        make_scenario("serv")


@pytest.mark.parametrize(
    ("name", "goal"),
    [("serve", [2.0, 0.0]), ("serve_i_play", [2.4, 0.0]), ("machine_fixed", [2.4, 0.0])],
)
def test_paper_goals(name: str, goal: list[float]) -> None:
    balls = make_scenario(name).sample(np.random.default_rng(0), 3)
    np.testing.assert_allclose(balls.goal, np.tile(goal, (3, 1)))
    assert make_scenario(name).name == name


def test_unknown_name_and_field_are_rejected() -> None:
    with pytest.raises(ValueError, match="unknown scenario 'serv'"):
        make_scenario("serv")
    with pytest.raises(ValueError, match="'machine_fixed': speed_sd: unknown field of Machine"):
        make_scenario("machine_fixed", speed_sd=0.1)
    with pytest.raises(ValueError, match="unknown scenario"):
        default_config("nope")


def test_overrides_reach_the_scenario() -> None:
    scenario = make_scenario("serve", physics="realistic", goal=(2.2, 0.1))
    assert scenario.physics.bounce == REALISTIC
    np.testing.assert_allclose(scenario.sample(np.random.default_rng(0), 2).goal[0], [2.2, 0.1])
    narrow = make_scenario("machine_oscillating", window=HitWindow(y_max=0.3), sweep=0.2)
    balls = narrow.sample(np.random.default_rng(0), 40)
    assert (np.abs(balls.hit_state[:, 1]) <= 0.3).all()


def test_invalid_config_values_are_rejected() -> None:
    with pytest.raises(ValueError, match="speed_std"):
        make_scenario("machine_fixed", speed_std=-1.0)
    with pytest.raises(ValueError, match="low <= high"):
        from ttdrake.scenarios.serve import ServeLaunch

        ServeLaunch(v_x=(-3.0, -5.0))
    with pytest.raises(ValueError, match="z_min < z_max"):
        HitWindow(z_min=0.5, z_max=0.4)


def test_an_impossible_distribution_fails_loudly() -> None:
    # Balls fired upwards at 20 m/s never land on the table: the redraw loop gives up clearly.
    scenario = make_scenario("machine_fixed", speed=20.0, elevation=40.0)
    scenario.max_rounds = 3
    with pytest.raises(RuntimeError, match="still illegal"):
        scenario.sample(np.random.default_rng(0), 5)
