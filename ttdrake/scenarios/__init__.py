"""Incoming-ball scenarios (the paper's six plus recorded rallies) and the noise profiles.

A scenario is a name (``SCENARIO_NAMES``), which picks a kind of ball distribution and its
default (``default_config``), and the world's physics. The four kinds and their typed configs:
``serve`` (``ServeConfig``), ``play`` (``PlayConfig``: serve + I/V/X-play), ``machine``
(``MachineConfig``: fixed or oscillating) and ``recorded`` (``RecordedConfig``). A scenario
file's ``world.balls`` (:class:`BallsConfig`) holds the distribution of its name's kind, so
every field of it can be set from YAML or ``--set world.balls.serve.launch.v_x=[-6, -5]``.

``make_scenario(name, physics=..., config=..., **overrides)`` builds a scenario: ``config`` (None:
the name's default) with ``overrides`` replacing its fields, flown with ``physics`` (a
``PhysicsConfig`` or a bounce-model name, "paper" or "realistic"; None: the paper's). Unknown
names raise ValueError, unknown fields a ``ConfigError`` (a ValueError).
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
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

# kind -> (config class, scenario constructor taking (config, name, physics))
_KINDS: dict[str, tuple[type, Callable[..., Scenario]]] = {
    "serve": (ServeConfig, BackhandServe),
    "play": (PlayConfig, ServeAndPlay),
    "machine": (MachineConfig, BallMachine),
    "recorded": (RecordedConfig, RecordedRallies),
}
# name -> (kind, default config factory)
_REGISTRY: dict[str, tuple[str, Callable[[], Any]]] = {
    "serve": ("serve", ServeConfig),
    "serve_i_play": ("play", i_play_config),
    "serve_v_play": ("play", v_play_config),
    "serve_x_play": ("play", x_play_config),
    "machine_fixed": ("machine", MachineConfig),
    "machine_oscillating": ("machine", oscillating_config),
    "recorded_rallies": ("recorded", RecordedConfig),
}


#: the kinds of ball distribution, the field names of BallsConfig
BALL_KINDS: tuple[str, ...] = tuple(_KINDS)


def scenario_kind(name: str) -> str:
    """The kind of the named scenario's distribution: a field name of :class:`BallsConfig`."""
    _check_name(name)
    return _REGISTRY[name][0]


def default_config(name: str) -> Any:
    """The default config dataclass of the named scenario (a new object each call)."""
    _check_name(name)
    return _REGISTRY[name][1]()


@dataclass
class BallsConfig:
    """A scenario file's ``world.balls``: the distribution of the scenario's kind (the one of
    ``scenario_kind(world.scenario)``); the others stay None. A section left None is the
    name's default (``default_config``); ``ttdrake.config.scenario.load_scenario`` reads a
    partial section over that default and writes the whole section into a run's config."""

    serve: ServeConfig | None = None  # kind "serve": the backhand serve
    play: PlayConfig | None = None  # kind "play": serve + I-, V- or X-play
    machine: MachineConfig | None = None  # kind "machine": a fixed or oscillating ball machine
    recorded: RecordedConfig | None = None  # kind "recorded": recorded rallies

    def mismatch(self, name: str) -> str | None:
        """The first section set that is not the named scenario's kind, with why (None: none)."""
        for other in BALL_KINDS:
            if other != scenario_kind(name) and getattr(self, other) is not None:
                return f"{other}: {wrong_section(other, name)}"
        return None

    def resolved(self, name: str) -> Any:
        """The named scenario's distribution: its kind's section, else the name's default."""
        why = self.mismatch(name)
        if why is not None:
            raise ValueError(why)
        section = getattr(self, scenario_kind(name))
        return copy.deepcopy(section) if section is not None else default_config(name)


def wrong_section(kind: str, name: str) -> str:
    """Why BallsConfig's section ``kind`` is not where scenario ``name`` draws its balls."""
    names = ", ".join(n for n, (k, _) in _REGISTRY.items() if k == kind)
    return (
        f"the section of scenarios {names}; scenario {name!r} draws its balls from section "
        f"{scenario_kind(name)!r}"
    )


def make_scenario(
    name: str,
    physics: PhysicsConfig | str | None = None,
    config: Any = None,
    **overrides: Any,
) -> Scenario:
    """The named scenario (one of SCENARIO_NAMES): ``config`` (None: the name's default) with
    ``overrides`` replacing its fields, flown with ``physics`` (a bounce-model name or a
    PhysicsConfig; None: the paper's)."""
    kind = scenario_kind(name)
    schema, build = _KINDS[kind]
    if config is None:
        config = default_config(name)
    elif not isinstance(config, schema):
        raise TypeError(f"scenario {name!r} takes a {schema.__name__}, got {type(config).__name__}")
    # The check every configuration goes through (ttdrake.config.loader): a ConfigError naming
    # the field, with the closest known names. Overrides are Python objects (a HitWindow), not
    # YAML, so the values themselves go to dataclasses.replace (which runs __post_init__).
    check_fields(schema, overrides, where=f"scenario {name!r}")
    if isinstance(physics, str):
        physics = PhysicsConfig.named(physics)
    return build(dataclasses.replace(config, **overrides), name, physics)


def _check_name(name: str) -> None:
    if name not in SCENARIO_NAMES:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(SCENARIO_NAMES)}")


__all__ = [
    "BALL_KINDS",
    "SCENARIO_NAMES",
    "BallsConfig",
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
    "scenario_kind",
    "wrong_section",
]
