"""The typed scenario: shipped files, one clear error per typo or bad value, overrides, round
trips, the links between sections and the closed loop's config objects."""

from __future__ import annotations

import argparse
import copy
from pathlib import Path

import numpy as np
import pytest

from ttdrake.config.loader import ConfigError
from ttdrake.config.run_args import scenario_to_run_args
from ttdrake.config.scenario import (
    SCENARIO_DIR,
    Scenario,
    dump_scenario,
    load_scenario,
    scenario_file,
)
from ttdrake.estimation.camera_model import default_stereo_rig, save_calibration
from ttdrake.learning.env import make_problem
from ttdrake.scenarios import SCENARIO_NAMES
from ttdrake.scenarios.recorded import default_rallies_path


def test_one_shipped_file_per_scenario_name():
    assert sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml")) == sorted(SCENARIO_NAMES)


@pytest.mark.parametrize("name", SCENARIO_NAMES)
def test_shipped_file_loads_and_builds_its_world(name, request):
    scenario = load_scenario(scenario_file(name))
    assert scenario.world.scenario == name
    assert scenario.plant.kind == "sim"
    # the controller models the world it is in (controller.model follows world.bounce)
    assert scenario.controller.model == scenario.world.bounce
    if name == "recorded_rallies" and not default_rallies_path().is_file():
        request.getfixturevalue("rallies_path")  # skips where the data is absent, fails under CI
        pytest.skip(f"no recorded rallies at {default_rallies_path()}")  # (data elsewhere)
    balls = make_problem(scenario.world).scenario.sample(np.random.default_rng(0), 2)
    assert len(balls) == 2
    args = scenario_to_run_args(scenario)
    assert args["scenario"] == name and args["plant_config"].world == scenario.world.bounce


# One typo per section, at several depths: (file text, the dotted path the error names).
TYPOS = [
    ("world:\n  scenaro: serve\n", "world.scenaro"),
    ("cameras:\n  widht: 640\n", "cameras.widht"),
    ("robot:\n  speed_scal: 0.5\n", "robot.speed_scal"),
    ("controller:\n  planner:\n    swing_mn_s: 0.2\n", "controller.planner.swing_mn_s"),
    (
        "controller:\n  latency:\n    camera_exposur_s: 0.002\n",
        "controller.latency.camera_exposur_s",
    ),
    ("learning:\n  agent:\n    critic_step: 5\n", "learning.agent.critic_step"),
    ("plant:\n  hardware:\n    rsi_prt: 1\n", "plant.hardware.rsi_prt"),
    ("plant:\n  sim:\n    latency:\n      state_age: 0\n", "plant.sim.latency.state_age"),
    ("wrld:\n  scenario: serve\n", "wrld"),
]


@pytest.mark.parametrize(("text", "path"), TYPOS)
def test_a_typo_names_the_file_and_the_field(tmp_path, text, path):
    file = tmp_path / "serve.yaml"
    file.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_scenario(file)
    assert str(info.value).startswith(f"{file}: {path}: unknown field")
    assert info.value.where == str(file) and info.value.path == path
    assert "did you mean" in str(info.value)  # each typo is one letter from a real field


# Bad values: a wrong type (yaml_load_typed refuses it) or a __post_init__ check.
BAD_VALUES = [
    (
        "controller:\n  planner:\n    swing_min_s: -0.1\n",
        "controller.planner.swing_min_s",
        "positive",
    ),
    ("controller:\n  planner:\n    time_scale: fast\n", "controller.planner.time_scale", "float"),
    ("learning:\n  agent:\n    hidden: 3.5\n", "learning.agent.hidden", "expected int"),
    (
        "learning:\n  agent:\n    warmup_action: [0, 2, 0]\n",
        "learning.agent.warmup_action",
        "-1, 1",
    ),
    ("learning:\n  episodes: 0\n", "learning.episodes", ">= 1"),
    ("world:\n  scenario: serv\n", "world.scenario", "unknown scenario 'serv'"),
    ("world:\n  bounce: bouncy\n", "world.bounce", "unknown bounce model"),
    ("world:\n  noise: loud\n", "world.noise", "unknown noise profile"),
    (
        "controller:\n  latency:\n    controller_lag_s: -1\n",
        "controller.latency.controller_lag_s",
        ">= 0",
    ),
    ("controller:\n  model: bouncy\n", "controller.model", "unknown bounce model"),
    ("robot:\n  q_ready: [0, 0]\n", "robot.q_ready", "6 finite values"),
    ("plant:\n  kind: robot\n", "plant.kind", "'sim', 'hardware'"),
    ("plant:\n  hardware:\n    rsi_port: 70000\n", "plant.hardware.rsi_port", "UDP port"),
    ("cameras: 3\n", "cameras", "expected a mapping of CamerasConfig"),
]


@pytest.mark.parametrize(("text", "path", "why"), BAD_VALUES)
def test_a_bad_value_names_the_file_and_the_field(tmp_path, text, path, why):
    file = tmp_path / "serve.yaml"
    file.write_text(text)
    with pytest.raises(ConfigError, match=why) as info:
        load_scenario(file)
    assert str(info.value).startswith(f"{file}: {path}: ")


def test_overrides_reach_any_depth_and_are_blamed_as_such(tmp_path):
    s = load_scenario(
        scenario_file("machine_fixed"),
        [
            "controller.planner.swing_min_s=0.2",
            "controller.goal=[2.2, -0.3]",
            "plant.hardware.camera_left=left.mp4",
            "world.bounce=realistic",
        ],
    )
    assert s.controller.planner.swing_min_s == 0.2
    assert s.controller.goal == [2.2, -0.3]
    assert s.plant.hardware.camera_left == "left.mp4"
    assert s.world.bounce == s.controller.model == "realistic"
    assert s.world.scenario == "machine_fixed"  # the file's, untouched
    with pytest.raises(ConfigError, match=r"^--set: controller\.planner\.swing_min_s: "):
        load_scenario(scenario_file("serve"), ["controller.planner.swing_min_s=-1"])
    with pytest.raises(ConfigError, match=r"^--set: expected path\.to\.field=value"):
        load_scenario(None, ["controller.planner.swing_min_s"])
    # a bare key reads under the given section (ttdrake learn's --set critic_steps=150)
    s = load_scenario(None, ["critic_steps=150"], bare_prefix="learning.agent")
    assert s.learning.agent.critic_steps == 150
    with pytest.raises(ConfigError, match=r"^--set: critic_steps: unknown field of Scenario"):
        load_scenario(None, ["critic_steps=150"])


def test_one_setting_one_value():
    s = load_scenario(None, ["robot.q_ready=[0.1, 0.2, -1.5, 0, 0.8, 0]", "robot.speed_scale=0.1"])
    assert s.controller.planner.q_ready == s.robot.q_ready == [0.1, 0.2, -1.5, 0.0, 0.8, 0.0]
    assert s.controller.planner.rsi_start == s.robot.q_ready  # RSI starts at the ready pose
    assert s.controller.planner.time_scale == 0.1
    # setting the planner's name of it moves the robot's too
    s = load_scenario(None, ["controller.planner.time_scale=0.5", "learning.agent.seed=7"])
    assert s.robot.speed_scale == 0.5 and s.learning.seed == 7
    with pytest.raises(ConfigError, match=r"controller\.planner\.time_scale: is the same setting"):
        load_scenario(None, ["robot.speed_scale=0.5", "controller.planner.time_scale=0.2"])
    # a value checked under the other name is reported where it was given
    with pytest.raises(ConfigError, match=r"^--set: controller\.planner\.time_scale: .*\(0, 1\]"):
        load_scenario(None, ["controller.planner.time_scale=2"])
    # a field that follows another keeps what a source set: a mismatch is then a choice
    s = load_scenario(None, ["world.bounce=realistic", "controller.model=paper"])
    assert (s.world.bounce, s.controller.model) == ("realistic", "paper")
    s = load_scenario(None, ["plant.sim.latency.camera_transfer_s=0.003"])
    assert s.controller.latency == s.plant.sim.latency
    assert s.controller.latency.camera_transfer_s == 0.003


def _changed() -> Scenario:
    s = load_scenario(
        scenario_file("serve_x_play"),
        [
            "world.bounce=realistic",
            "controller.planner.rsi_start=null",
            "controller.stop_before_hit_s=0.2",
            "controller.planner.roll_offsets_deg=[]",
            "plant.kind=hardware",
            "plant.hardware.camera_right=rtsp://cam/right",
            "plant.hardware.controller_host=192.168.1.20",
            "learning.agent.warmup_action=[0.1, 0.5, -0.2]",
            "robot.speed_scale=0.3",
        ],
    )
    assert s.controller.planner.rsi_start is None
    return s


@pytest.mark.parametrize("changes", [False, True])
def test_dump_then_load_is_equal(tmp_path, changes):
    # resolved scenarios (load_scenario fills in world.balls: Scenario() leaves it to the name)
    for s in (load_scenario(), load_scenario(scenario_file("serve")), _changed()):
        path = tmp_path / "config.yaml"
        text = dump_scenario(s, path, changes=changes)
        assert path.read_text() == text
        assert load_scenario(path) == s
    if changes:
        assert dump_scenario(Scenario(), changes=True).count("\n") == 2  # header and "{}"


def test_calibration_file_is_the_rig_and_its_errors_name_both_files(tmp_path):
    rig = default_stereo_rig(320, 256)
    calib = tmp_path / "calib.yaml"
    save_calibration(calib, rig, extra={"rms_left_px": 0.2, "board": {"cols": 8, "rows": 5}})
    s = load_scenario(None, [f"cameras.calibration={calib}"])
    got = s.cameras.rig()
    np.testing.assert_allclose(got.left.K, rig.left.K)
    np.testing.assert_allclose(got.right.R_TC, rig.right.R_TC)
    assert scenario_to_run_args(s)["plant_config"].rig.left.width == 320
    calib.write_text(calib.read_text().replace("fx:", "fxx:", 1))
    with pytest.raises(ConfigError) as info:
        load_scenario(None, [f"cameras.calibration={calib}"])
    message = str(info.value)
    assert message.startswith("--set: cameras.calibration: ")
    assert f"{calib}: cameras.camera_left.fxx: unknown field" in message
    with pytest.raises(ConfigError, match="cannot read"):
        load_scenario(None, [f"cameras.calibration={tmp_path / 'none.yaml'}"])


def test_run_args_build_the_closed_loops_configs():
    s = load_scenario(scenario_file("serve"), ["robot.speed_scale=0.25", "world.bounce=realistic"])
    args = scenario_to_run_args(s)
    plant = args["plant_config"]
    assert plant.world == "realistic" and plant.cameras == "fast"
    assert plant.q_start == s.robot.q_ready and plant.guard.speed_override == 0.25
    assert (
        args["controller_config"] == s.controller and args["controller_config"] is not s.controller
    )
    assert args["controller_config"].planner.time_scale == 0.25
    assert args["agent"] == s.learning.agent and args["episodes"] == 200
    hw = scenario_to_run_args(
        load_scenario(None, ["plant.kind=hardware", "plant.hardware.rsi_port=49200"])
    )
    assert hw["rsi_config"].port == 49200 and hw["camera_left"] == 0
    assert hw["hardware_plant_config"].camera_period_s == pytest.approx(1 / 150)
    moved = load_scenario(None, ["robot.base_p_TK=[-0.9, 0, -0.63]"])
    with pytest.raises(ConfigError, match=r"robot\.base_p_TK: the closed loop places the arm"):
        scenario_to_run_args(moved)
    with pytest.raises(ConfigError, match=r"world\.noise: 'robot' is a one-step"):
        scenario_to_run_args(load_scenario(None, ["world.noise=robot"]))


def _learn_args(*argv: str) -> argparse.Namespace:
    from ttdrake.cli import learn

    parser = argparse.ArgumentParser()
    learn.register(parser.add_subparsers())
    return parser.parse_args(["learn", *argv])


def test_learn_reads_its_options_config_and_sets_through_the_scenario(tmp_path):
    from ttdrake.cli.learn import learn_scenario

    agent_file = tmp_path / "my_aprg.yaml"
    agent_file.write_text("hidden: 32\nwarmup_action: [0.0, 0.5, 0.1]\n")
    args = _learn_args(
        "--scenario", "machine_fixed", "--seed", "3", "--config", str(agent_file),
        "--set", "critic_steps=150", "--set", "learning.episodes=7",
    )  # fmt: skip
    s = learn_scenario(args)
    agent = s.learning.agent
    assert (agent.hidden, agent.critic_steps, agent.warmup_action) == (32, 150, [0.0, 0.5, 0.1])
    assert agent.critic_prior and agent.seed == 3 == s.learning.seed
    assert (args.scenario, args.episodes, args.seed) == ("machine_fixed", 7, 3)
    assert not learn_scenario(_learn_args("--paper-critic")).learning.agent.critic_prior
    # a whole scenario file works as --config too; its world wins over the options' defaults
    args = _learn_args("--config", str(scenario_file("serve_v_play")), "--set", "warmup=5")
    s = learn_scenario(args)
    assert args.scenario == "serve_v_play" and s.learning.agent.warmup == 5
    agent_file.write_text("hiden: 32\n")
    with pytest.raises(ConfigError, match=rf"^{agent_file}: hiden: unknown field of AprgConfig"):
        learn_scenario(_learn_args("--config", str(agent_file)))


def test_defaults_are_not_shared_or_changed(tmp_path):
    base = Scenario()
    before = copy.deepcopy(base)
    s = load_scenario(None, ["controller.latency.camera_transfer_s=0.01"], defaults=base)
    assert base == before and s.controller.latency is not base.controller.latency
    from ttdrake.config.latency import SIM_LATENCY, sim_latency

    assert SIM_LATENCY == sim_latency()


def test_shipped_files_are_plain_yaml_mappings():
    # the files hold only what they mean to set: each key is a real field (checked on load)
    import yaml

    for path in Path(SCENARIO_DIR).glob("*.yaml"):
        data = yaml.safe_load(path.read_text())
        assert set(data) == {"world", "cameras", "robot", "controller", "learning", "plant"}
