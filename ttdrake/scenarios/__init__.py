"""Incoming-ball scenarios (the paper's six plus recorded rallies) and the noise profiles.

``make_scenario(name, **overrides)`` builds a scenario by name; overrides replace fields of that
scenario's typed config dataclass (``physics`` also takes a bounce-model name, "paper" or
"realistic"). Unknown names raise ValueError, unknown fields a ``ConfigError`` (a ValueError).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from ttdrake.config.loader import check_fields
from ttdrake.physics.config import PhysicsConfig
from ttdrake.scenarios.base import IncomingBalls, Scenario
from ttdrake.scenarios.machine import BallMachine, MachineConfig, oscillating_config
from ttdrake.scenarios.play import (
    DriveLaunch,
    PlayConfig,
    ServeAndPlay,
    i_play_config,
    v_play_config,
    x_play_config,
)
from ttdrake.scenarios.recorded import RecordedConfig, RecordedRallies
from ttdrake.scenarios.serve import BackhandServe, ServeConfig, ServeLaunch

SCENARIO_NAMES: tuple[str, ...] = (
    "serve",
    "serve_i_play",
    "serve_v_play",
    "serve_x_play",
    "machine_fixed",
    "machine_oscillating",
    "recorded_rallies",
)

# name -> (default config factory, scenario constructor taking (config, name))
_REGISTRY: dict[str, tuple[Callable[[], Any], Callable[[Any, str], Scenario]]] = {
    "serve": (ServeConfig, BackhandServe),
    "serve_i_play": (i_play_config, ServeAndPlay),
    "serve_v_play": (v_play_config, ServeAndPlay),
    "serve_x_play": (x_play_config, ServeAndPlay),
    "machine_fixed": (MachineConfig, BallMachine),
    "machine_oscillating": (oscillating_config, BallMachine),
    "recorded_rallies": (RecordedConfig, RecordedRallies),
}


def default_config(name: str) -> Any:
    """The default config dataclass of the named scenario."""
    _check_name(name)
    return _REGISTRY[name][0]()


def make_scenario(name: str, **overrides: Any) -> Scenario:
    """The named scenario (one of SCENARIO_NAMES) with its config's fields overridden."""
    _check_name(name)
    factory, build = _REGISTRY[name]
    config = factory()
    # The check every configuration goes through (ttdrake.config.loader): a ConfigError naming
    # the field, with the closest known names. Overrides are Python objects (a HitWindow, a
    # PhysicsConfig), not YAML, so the values themselves go to dataclasses.replace.
    check_fields(type(config), overrides, where=f"scenario {name!r}")
    if isinstance(overrides.get("physics"), str):
        overrides["physics"] = PhysicsConfig.named(overrides["physics"])
    return build(dataclasses.replace(config, **overrides), name)


def _check_name(name: str) -> None:
    if name not in SCENARIO_NAMES:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(SCENARIO_NAMES)}")


__all__ = [
    "SCENARIO_NAMES",
    "BackhandServe",
    "BallMachine",
    "DriveLaunch",
    "MachineConfig",
    "PlayConfig",
    "RecordedConfig",
    "RecordedRallies",
    "ServeAndPlay",
    "IncomingBalls",
    "Scenario",
    "ServeConfig",
    "ServeLaunch",
    "default_config",
    "make_scenario",
]
