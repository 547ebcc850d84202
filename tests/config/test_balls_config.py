"""The incoming balls from YAML (``world.balls``): every field of a scenario's distribution is
configurable, a partial section is read over the name's default, a section of another kind is
an error, and the balls drawn (in the one-step world, the closed loop's run arguments and the
robot session's goals) follow what the file says."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml

from ttdrake.config.loader import ConfigError
from ttdrake.config.run_args import scenario_to_run_args
from ttdrake.config.scenario import dump_scenario, load_scenario, scenario_file
from ttdrake.learning.env import EnvConfig, make_problem
from ttdrake.scenarios import (
    SCENARIO_NAMES,
    BallsConfig,
    PlayConfig,
    default_config,
    make_scenario,
    scenario_kind,
)


@pytest.mark.parametrize("name", SCENARIO_NAMES)
def test_shipped_file_lists_its_names_distribution(name):
    # the shipped file shows the whole distribution, and it is the library's default (no drift)
    data = yaml.safe_load(scenario_file(name).read_text())
    assert list(data["world"]["balls"]) == [scenario_kind(name)]
    s = load_scenario(scenario_file(name))
    assert getattr(s.world.balls, scenario_kind(name)) == default_config(name)
    assert dataclasses.asdict(default_config(name)) == data["world"]["balls"][scenario_kind(name)]


def test_a_partial_section_is_read_over_the_names_default_and_reaches_the_balls():
    s = load_scenario(
        scenario_file("serve_v_play"),
        ["world.balls.play.serve_every=4", "world.balls.play.drive.v_x=[-5.5, -5.5]"],
    )
    play = s.world.balls.play
    assert play.placement_centres == [0.35, -0.35]  # serve_v_play's, not PlayConfig()'s [0.0]
    assert play.serve_every == 4 and play.drive.v_x == [-5.5, -5.5]
    balls = make_problem(s.world).scenario.sample(np.random.default_rng(1), 8)
    serve = np.arange(8) % 4 == 0
    np.testing.assert_array_equal(balls.launch[~serve, 3], -5.5)  # every drive at the set speed
    assert np.all(balls.launch[serve, 3] <= -4.5)  # serves from the serve's own interval
    assert not np.any(balls.launch[serve, 3] == -5.5)


def test_goals_and_launch_intervals_from_yaml(tmp_path):
    file = tmp_path / "mine.yaml"
    file.write_text(
        "world:\n  scenario: serve\n  balls:\n    serve:\n      goal: [2.3, -0.25]\n"
        "      launch:\n        v_y: [0.1, 0.2]\n        w_z: [0, 0]\n"
    )
    s = load_scenario(file)
    balls = make_problem(s.world).scenario.sample(np.random.default_rng(0), 6)
    np.testing.assert_array_equal(balls.goal, np.tile([2.3, -0.25], (6, 1)))
    assert np.all((balls.launch[:, 4] >= 0.1) & (balls.launch[:, 4] <= 0.2))
    np.testing.assert_array_equal(balls.launch[:, 8], 0.0)
    untouched = s.world.balls.serve.launch
    assert untouched.v_x == default_config("serve").launch.v_x  # the rest is the default
    # the run's resolved configuration holds the whole distribution and loads back equal
    out = tmp_path / "config.yaml"
    dump_scenario(s, out)
    assert load_scenario(out) == s


def test_another_scenario_starts_from_its_own_distribution():
    # serve.yaml lists the serve's distribution; naming another scenario drops it
    s = load_scenario(scenario_file("serve"), ["world.scenario=machine_oscillating"])
    assert s.world.balls.serve is None
    assert s.world.balls.machine == default_config("machine_oscillating")
    assert s.world.balls.machine.sweep == pytest.approx(0.38)
    # and within one kind, the new name's default, not the old one's
    s = load_scenario(scenario_file("serve_x_play"), ["world.scenario=serve_i_play"])
    assert s.world.balls.play.goals == [[2.4, 0.0]]


def test_a_section_of_another_kind_names_file_field_and_the_right_section(tmp_path):
    file = tmp_path / "bad.yaml"
    file.write_text("world:\n  scenario: serve\n  balls:\n    machine:\n      speed: 7.0\n")
    with pytest.raises(ConfigError) as info:
        load_scenario(file)
    assert info.value.where == str(file) and info.value.path == "world.balls.machine"
    assert "scenario 'serve' draws its balls from section 'serve'" in str(info.value)
    with pytest.raises(ValueError, match="balls.play: the section of scenarios serve_i_play"):
        EnvConfig(scenario="serve", balls=BallsConfig(play=PlayConfig()))


@pytest.mark.parametrize(
    ("item", "path", "why"),
    [
        ("world.balls.serve.launch.v_xx=[1, 2]", "world.balls.serve.launch.v_xx", "did you mean"),
        ("world.balls.serve.launch.v_x=[-4, -5]", "world.balls.serve.launch.v_x", "low <= high"),
        ("world.balls.serve.goal=[2.2]", "world.balls.serve.goal", "2 finite numbers"),
        ("world.balls.serve.window.z_min=0.9", "world.balls.serve.window.z_min", "z_min < z_max"),
        ("world.balls.serve.launch.z=[.nan, 1]", "world.balls.serve.launch.z", "finite"),
    ],
)
def test_bad_balls_name_the_field(item, path, why):
    with pytest.raises(ConfigError, match=why) as info:
        load_scenario(scenario_file("serve"), [item])
    assert info.value.path == path and info.value.where == "--set"


def test_the_recorded_rallies_path_is_configuration(tmp_path, rallies_path):
    missing = tmp_path / "nowhere" / "rallies.json"
    s = load_scenario(scenario_file("recorded_rallies"), [f"world.balls.recorded.path={missing}"])
    with pytest.raises(FileNotFoundError, match="world.balls.recorded.path"):
        make_problem(s.world)
    s = load_scenario(
        scenario_file("recorded_rallies"),
        [f"world.balls.recorded.path={rallies_path}", "world.balls.recorded.goal=[2.1, 0.2]"],
    )
    scenario = make_problem(s.world).scenario
    assert scenario.n_records > 1000
    np.testing.assert_array_equal(scenario.sample(np.random.default_rng(0), 3).goal[:, 1], 0.2)


def test_the_closed_loop_and_the_robot_session_take_the_distribution():
    s = load_scenario(scenario_file("serve_x_play"), ["world.balls.play.goals=[[2.1, 0.4]]"])
    sim = scenario_to_run_args(s)
    assert sim["scenario"] == "serve_x_play" and sim["balls"].goals == [[2.1, 0.4]]
    built = make_scenario(sim["scenario"], physics="paper", config=sim["balls"])
    np.testing.assert_array_equal(built.sample(np.random.default_rng(0), 2).goal, [[2.1, 0.4]] * 2)
    robot = scenario_to_run_args(
        load_scenario(scenario_file("serve_x_play"), ["plant.kind=hardware"])
    )
    # the robot session's goal of ball i is the distribution's (x-play alternates sides)
    goals = [robot["balls"].goal_at(np.array([i]))[0].tolist() for i in range(3)]
    assert goals == [[2.2, -0.3], [2.2, 0.3], [2.2, -0.3]]
