"""The explicit config objects of the closed loop a :class:`~ttdrake.config.scenario.Scenario`
describes: what ``ttdrake simulate`` (``ttdrake.systems.simulate_run.run_simulation``) and the
hardware loop take.

The systems and hardware dataclasses are imported when called, not at import time: the library
imports no ``ttdrake.systems`` or ``ttdrake.hardware`` (a test checks it).
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

from ttdrake.config.loader import ConfigError
from ttdrake.config.scenario import Scenario
from ttdrake.kinematics.robot import X_TK

WHERE = "scenario"


def scenario_to_run_args(scenario: Scenario) -> dict[str, Any]:
    """Keyword arguments for the closed loop of ``scenario`` (new objects; the scenario is not
    shared).

    ``plant.kind == "sim"``: those of ``run_simulation`` after its output folder,
    ``run_simulation(out_dir, **scenario_to_run_args(scenario))``: ``episodes``,
    ``plant_config`` (``SimPlantConfig``: the world's bounce model, the rig, the simulated
    cameras and latencies, the ready pose as the RSI start, the guard's speed override),
    ``controller_config``, ``agent`` (``AprgConfig``), ``scenario`` (the name), ``balls``
    (its distribution, ``world.balls`` resolved) and ``seed``.

    ``"hardware"``: ``rsi_config`` (``RsiDriverConfig``), ``hardware_plant_config``
    (``HardwarePlantConfig``), ``camera_left`` / ``camera_right`` (capture sources),
    ``trigger``, ``rig``, ``safety`` (``SafetyConfig``: the session's speed override is
    ``robot.speed_scale``), ``controller_config``, ``agent``, ``scenario``, ``balls`` (the
    goal of each ball is the distribution's), ``episodes``, ``seed``.

    ConfigError for what the closed loop cannot honour yet: a robot base other than
    ``kinematics.robot.X_TK`` (the plant and the planner weld the arm there) and a one-step
    noise profile (the closed loop's errors come from its cameras, estimator and arm).
    """
    from ttdrake.hardware.rsi_guard import GuardConfig

    _check_closed_loop(scenario)
    rig = scenario.cameras.rig()
    guard = GuardConfig(speed_override=scenario.robot.speed_scale)
    common: dict[str, Any] = dict(
        episodes=scenario.learning.episodes,
        controller_config=copy.deepcopy(scenario.controller),
        agent=copy.deepcopy(scenario.learning.agent),
        scenario=scenario.world.scenario,
        balls=scenario.world.balls.resolved(scenario.world.scenario),
        seed=scenario.learning.seed,
    )
    if scenario.plant.kind == "sim":
        from ttdrake.systems.sim_plant import SimPlantConfig

        sim = scenario.plant.sim
        plant_config = SimPlantConfig(
            world=scenario.world.bounce,
            cameras=sim.cameras,
            rig=rig,
            latency=copy.deepcopy(sim.latency),
            guard=guard,
            q_start=list(scenario.robot.q_ready),
            seed=sim.seed,
        )
        return dict(plant_config=plant_config, **common)
    from ttdrake.hardware.plant import HardwarePlantConfig
    from ttdrake.hardware.rsi_driver import RsiDriverConfig
    from ttdrake.systems.hardware_run import SafetyConfig

    hw = scenario.plant.hardware
    rsi = RsiDriverConfig(
        host=hw.rsi_host, port=hw.rsi_port, controller_host=hw.controller_host, guard=guard
    )
    plant = HardwarePlantConfig(
        camera_period_s=1.0 / rig.left.rate_hz,
        image_width=rig.left.width,
        image_height=rig.left.height,
    )
    return dict(
        rsi_config=rsi,
        hardware_plant_config=plant,
        camera_left=hw.camera_left,
        camera_right=hw.camera_right,
        trigger=hw.trigger,
        rig=rig,
        safety=SafetyConfig(
            speed_override=scenario.robot.speed_scale,
            ready_tolerance_rad=float(np.deg2rad(hw.ready_tolerance_deg)),
            connect_timeout_s=hw.connect_timeout_s,
        ),
        **common,
    )


def _check_closed_loop(scenario: Scenario) -> None:
    robot = scenario.robot
    p_TK = X_TK.translation()
    if not np.allclose(robot.base_p_TK, p_TK) or not np.allclose(robot.base_rpy_TK, 0.0):
        raise ConfigError(
            WHERE,
            "robot.base_p_TK",
            f"the closed loop places the arm at kinematics.robot.X_TK ({p_TK.tolist()} m, no "
            "rotation); another base pose is not wired into the plant and the planner yet",
        )
    if scenario.world.mismatch != "none":
        raise ConfigError(
            WHERE,
            "world.mismatch",
            f"{scenario.world.mismatch!r} is a one-step world (ttdrake learn); the closed loop's "
            "simulated plant does not model a mismatched world yet: use 'none'",
        )
    if scenario.world.noise != "none":
        raise ConfigError(
            WHERE,
            "world.noise",
            f"{scenario.world.noise!r} is a one-step world's noise profile (ttdrake learn); the "
            "closed loop's errors come from its simulated cameras, estimator and arm: use 'none'",
        )
