"""The scenario: every setting of a run in one typed dataclass, which is also the YAML schema.

As in Drake's examples/hardware_sim, a run is described by a :class:`Scenario` loaded with
``yaml_load_typed`` from a file, then from ``--set path.to.field=value`` overrides
(:func:`load_scenario`), and written back resolved (:func:`dump_scenario`). Its sections reuse
the library's own config dataclasses:

==============  ==========================================  =====================================
section         type                                        what
==============  ==========================================  =====================================
``world``       ``ttdrake.learning.env.EnvConfig``          incoming balls (a scenario name and
                                                            ``balls``, its distribution), the
                                                            world's bounce model, the one-step
                                                            world's noise
``cameras``     :class:`CamerasConfig`                      the stereo rig: a calibration file
                                                            or the default rig's resolution
``robot``       :class:`RobotConfig`                        base pose, ready pose, speed scale
``controller``  ``ttdrake.config.controller                 the controller's models, its planner
                .ControllerConfig``                         (``PlannerConfig``), latencies
                                                            (``LatencyConfig``) and timing
``learning``    :class:`LearningConfig`                     the agent (``AprgConfig``), episodes,
                                                            seed
``plant``       :class:`PlantConfig`                        ``sim`` or ``hardware`` (RSI address,
                                                            camera sources)
==============  ==========================================  =====================================

The arm's kinematics, limits and racket mount stay in the model files (``models/``).

One setting, one value. Where two library configs hold the same setting, the scenario keeps them
equal: ``robot.q_ready`` is ``controller.planner.q_ready``, ``robot.speed_scale`` is
``controller.planner.time_scale`` and ``learning.seed`` is ``learning.agent.seed`` (set either;
setting both to different values in one source is an error). Some fields follow another unless a
source sets them: ``controller.planner.rsi_start`` (the RSI window's centre) follows
``robot.q_ready``, ``controller.model`` follows ``world.bounce``, ``controller.latency``
follows ``plant.sim.latency`` and ``controller.seed`` (the policy's exploration draws) follows
``learning.seed`` (the controller models the world it is in, as
``build_simulated_loop`` does; setting them makes a mismatch, which is then a choice).

The incoming balls: ``world.scenario`` names a scenario, which picks a kind of distribution and
its default; ``world.balls`` (``ttdrake.scenarios.BallsConfig``) holds that kind's section
(``serve``, ``play``, ``machine`` or ``recorded``: every launch interval, goal, machine setting,
the recorded rallies' path and the hit window), the world's physics is ``world.bounce``. A
source that sets part of the section is read over the name's default (``serve_v_play``'s
placements stay when only ``serve_every`` is set); a source that names another scenario starts
from that name's default (an earlier source's section is dropped); a section of another kind is
an error. The resolved scenario holds the whole section, so a run's ``config.yaml`` states the
distribution it drew from.

Every error is one :class:`~ttdrake.config.loader.ConfigError` naming the source and the field
(``serve.yaml: controller.planner.swing_min_s: ...``). The shipped files, one per name in
``ttdrake.scenarios.SCENARIO_NAMES``, are in ``ttdrake/config/scenarios/``
(:func:`scenario_file`). Paths in a scenario (``cameras.calibration``) are relative to the
working directory.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ttdrake.config.controller import ControllerConfig
from ttdrake.config.latency import LatencyConfig, sim_latency
from ttdrake.config.loader import (
    ConfigError,
    Source,
    dump_typed,
    load_typed,
    overrides_to_data,
    read_yaml,
    set_paths,
    validated,
)
from ttdrake.estimation.camera_model import (
    DEFAULT_RATE_HZ,
    StereoRig,
    default_stereo_rig,
    load_calibration,
)
from ttdrake.kinematics.kr6 import NUM_JOINTS, Q_READY
from ttdrake.kinematics.robot import BASE_X, BASE_Z
from ttdrake.learning.aprg import AprgConfig
from ttdrake.learning.env import EnvConfig
from ttdrake.scenarios import (
    BALL_KINDS,
    SCENARIO_NAMES,
    BallsConfig,
    default_config,
    scenario_kind,
    wrong_section,
)

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
PLANT_KINDS = ("sim", "hardware")
SIM_CAMERA_MODES = ("fast", "rendered")
TRIGGERS = ("software", "hardware")


@dataclass
class CamerasConfig:
    """The stereo rig: a calibration file, or the default ceiling rig at a resolution."""

    calibration: str | None = None  # calibration file (ttdrake calibrate); None: the default rig
    width: int = 640  # px, image width of the default rig (unused with a calibration file)
    height: int = 512  # px, image height of the default rig
    rate_hz: float = DEFAULT_RATE_HZ  # Hz, frame rate of the default rig

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"width and height must be > 0 px, got {self.width}x{self.height}")
        if not (np.isfinite(self.rate_hz) and self.rate_hz > 0.0):
            raise ValueError(f"rate_hz must be > 0 Hz, got {self.rate_hz}")

    def rig(self) -> StereoRig:
        """The rig: the calibration file's cameras, else ``default_stereo_rig``."""
        if self.calibration is not None:
            return load_calibration(self.calibration)
        return default_stereo_rig(self.width, self.height, self.rate_hz)


@dataclass
class RobotConfig:
    """Where the KR6 stands and how it starts; its kinematics and limits are in ``models/``. K is
    the robot's base frame (``base_link``; ``X_TK`` of ``ttdrake.kinematics.robot``)."""

    base_p_TK: list[float] = field(default_factory=lambda: [BASE_X, 0.0, BASE_Z])  # m, K in T
    base_rpy_TK: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # rad, K in T
    # rad, the ready pose A1..A6: RSI starts there, strokes return there (the planner's q_ready)
    q_ready: list[float] = field(default_factory=lambda: Q_READY.tolist())
    # (0, 1], the strokes' speed: the planner's time_scale and the RSI guard's speed override
    # (0.1 for first runs on the robot)
    speed_scale: float = 1.0

    def __post_init__(self) -> None:
        self.base_p_TK = [float(x) for x in self.base_p_TK]
        self.base_rpy_TK = [float(x) for x in self.base_rpy_TK]
        self.q_ready = [float(q) for q in self.q_ready]
        for name, n in (("base_p_TK", 3), ("base_rpy_TK", 3), ("q_ready", NUM_JOINTS)):
            value = getattr(self, name)
            if len(value) != n or not np.all(np.isfinite(value)):
                raise ValueError(f"{name} must be {n} finite values, got {value}")
        if not 0.0 < self.speed_scale <= 1.0:
            raise ValueError(f"speed_scale must be in (0, 1], got {self.speed_scale}")


@dataclass
class LearningConfig:
    """Online learning: the agent and how many balls it learns from."""

    # the agent's hyperparameters; agent.critic_prior is the critic kind (true: the model-prior
    # critic, this project's default; false: the paper's critic)
    agent: AprgConfig = field(default_factory=lambda: AprgConfig(critic_prior=True))
    episodes: int = 200  # balls to learn from (the paper's budget)
    seed: int = 0  # the run's seed: the agent's (agent.seed, the same value) and the balls'

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")


@dataclass
class SimPlantSection:
    """The simulated plant (``ttdrake.systems.sim_plant``): what differs from its defaults."""

    cameras: str = "fast"  # "fast" (projected detections) or "rendered" (RgbdSensor images)
    # s, the simulated arm's and cameras' true latencies (the controller's model of them is
    # controller.latency, which follows this unless set)
    latency: LatencyConfig = field(default_factory=sim_latency)
    seed: int = 0  # the simulated cameras' random draws

    def __post_init__(self) -> None:
        if self.cameras not in SIM_CAMERA_MODES:
            raise ValueError(f"cameras must be one of {SIM_CAMERA_MODES}, got {self.cameras!r}")


@dataclass
class HardwarePlantSection:
    """The KR6 over RSI and the two cameras (``ttdrake.hardware``)."""

    rsi_host: str = "0.0.0.0"  # address the PC's RSI driver binds (its RSI network address)
    rsi_port: int = 49152  # UDP port, as in the controller's RSI Ethernet configuration
    controller_host: str | None = None  # accept RSI datagrams only from here (None: any)
    camera_left: int | str = 0  # capture source: a device index, a video file or a stream URL
    camera_right: int | str = 1  # capture source of the right camera
    trigger: str = "software"  # "software": pair frames by time stamp; "hardware": one trigger
    # s, how long a session waits for the controller's first RSI datagram (the KRL program's
    # RSI_ON) before it gives up
    connect_timeout_s: float = 10.0
    # deg, per joint: a session starts only with the arm this close to robot.q_ready
    ready_tolerance_deg: float = 1.0

    def __post_init__(self) -> None:
        for name in ("connect_timeout_s", "ready_tolerance_deg"):
            if not float(getattr(self, name)) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0 < self.rsi_port < 65536:
            raise ValueError(f"rsi_port must be a UDP port (1-65535), got {self.rsi_port}")
        if self.trigger not in TRIGGERS:
            raise ValueError(f"trigger must be one of {TRIGGERS}, got {self.trigger!r}")


@dataclass
class PlantConfig:
    """What the controller drives: the simulation or the robot (the same ports either way)."""

    kind: str = "sim"  # "sim": the simulated plant; "hardware": the robot and its cameras
    sim: SimPlantSection = field(default_factory=SimPlantSection)  # used with kind "sim"
    hardware: HardwarePlantSection = field(default_factory=HardwarePlantSection)  # "hardware"

    def __post_init__(self) -> None:
        if self.kind not in PLANT_KINDS:
            raise ValueError(f"kind must be one of {PLANT_KINDS}, got {self.kind!r}")


def _default_controller() -> ControllerConfig:
    # Consistent with the links of the module docstring: the controller models the default world.
    return ControllerConfig(model=EnvConfig().bounce, latency=sim_latency())


@dataclass
class Scenario:
    """A whole run (see the module docstring for the sections and the links between them)."""

    world: EnvConfig = field(default_factory=EnvConfig)  # balls, physics, one-step noise
    cameras: CamerasConfig = field(default_factory=CamerasConfig)  # the stereo rig
    robot: RobotConfig = field(default_factory=RobotConfig)  # base, ready pose, speed
    controller: ControllerConfig = field(default_factory=_default_controller)  # the controller
    learning: LearningConfig = field(default_factory=LearningConfig)  # the agent, episodes
    plant: PlantConfig = field(default_factory=PlantConfig)  # simulation or hardware


#: (a, b): one setting held in two library configs; a source sets either.
SAME: tuple[tuple[str, str], ...] = (
    ("robot.q_ready", "controller.planner.q_ready"),
    ("robot.speed_scale", "controller.planner.time_scale"),
    ("learning.seed", "learning.agent.seed"),
)
#: (b, a): b takes a's value unless a source sets b.
FOLLOWS: tuple[tuple[str, str], ...] = (
    ("controller.planner.rsi_start", "robot.q_ready"),
    ("controller.model", "world.bounce"),
    ("controller.latency", "plant.sim.latency"),
    ("controller.seed", "learning.seed"),
)


def scenario_file(name: str) -> Path:
    """The shipped scenario file of a name in ``SCENARIO_NAMES``."""
    path = SCENARIO_DIR / f"{name}.yaml"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml")))
        raise ValueError(f"no shipped scenario {name!r}; known: {known}")
    return path


def load_scenario(
    path: str | Path | None = None,
    overrides: Sequence[str] = (),
    *,
    defaults: Scenario | None = None,
    bare_prefix: str | None = None,
) -> Scenario:
    """The scenario of ``defaults`` (None: ``Scenario()``), then the file at ``path``, then the
    ``path.to.field=value`` ``overrides`` (values parsed as YAML; a key without a dot is read
    under ``bare_prefix`` when given, e.g. ``"learning.agent"``). Checked as a whole at the end;
    any problem is one ``ConfigError`` naming the source and the dotted field path."""
    scenario = copy.deepcopy(defaults) if defaults is not None else Scenario()
    stages: list[tuple[str, Any]] = []
    if path is not None:
        stages.append((str(path), read_yaml(path)))
    if overrides:
        data, where = overrides_to_data(overrides, bare_prefix)
        stages.append((where, data))
    sources: list[Source] = []
    ever: set[str] = set()
    for where, data in stages:
        _prepare_balls(scenario.world, data, where)
        scenario = load_typed(Scenario, data, defaults=scenario, where=where, validate=False)
        paths = set_paths(data)
        _same(scenario, paths, where)
        ever |= paths
        sources.append((where, paths))
    for b, a in FOLLOWS:
        if b not in ever:
            _set(scenario, b, copy.deepcopy(_get(scenario, a)))
    world = scenario.world
    if world.scenario in SCENARIO_NAMES and world.balls.mismatch(world.scenario) is None:
        # The whole distribution in the resolved scenario (and so in a run's config.yaml).
        setattr(world.balls, scenario_kind(world.scenario), world.balls.resolved(world.scenario))
    try:
        scenario = validated(scenario, sources)
    except ConfigError as exc:
        raise _at_alias(exc, sources) from exc
    try:
        scenario.cameras.rig()
    except ConfigError as exc:
        where = next((w for w, p in reversed(sources) if "cameras.calibration" in p), "defaults")
        raise ConfigError(where, "cameras.calibration", str(exc)) from exc
    return scenario


def dump_scenario(scenario: Scenario, path: str | Path | None = None, changes: bool = False) -> str:
    """The scenario as YAML (``yaml_dump_typed``; with ``changes`` only what differs from
    ``Scenario()``), written to ``path`` when given. ``load_scenario`` reads a resolved scenario
    (one it returned) back equal."""
    text = "# ttdrake scenario (ttdrake.config.scenario), resolved\n" + dump_typed(
        scenario, Scenario() if changes else None
    )
    if path is not None:
        Path(path).write_text(text)
    return text


def _get(obj: Any, path: str) -> Any:
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def _set(obj: Any, path: str, value: Any) -> None:
    *parents, leaf = path.split(".")
    setattr(_get(obj, ".".join(parents)) if parents else obj, leaf, value)


def _at_alias(exc: ConfigError, sources: list[Source]) -> ConfigError:
    """``exc`` reported at the other name of a SAME pair when only that one was given."""
    for a, b in SAME:
        for here, there in ((a, b), (b, a)):
            if exc.path == here and not any(here in p for _, p in sources):
                where = next((w for w, p in reversed(sources) if there in p), None)
                if where is not None:
                    return ConfigError(where, there, f"{exc.detail} (it is {here})")
    return exc


def _prepare_balls(world: EnvConfig, data: Any, where: str) -> None:
    """Ready ``world.balls`` for one source's ``data``: a source that names another scenario
    starts from that name's distribution (an earlier source's section is dropped), and a
    section the source sets is read over the name's default (``serve_v_play``'s placements
    stay when only ``serve_every`` is set). A section of another kind is a ConfigError."""
    section = data.get("world") if isinstance(data, dict) else None
    if not isinstance(section, dict):
        return
    name = section.get("scenario", world.scenario)
    if name not in SCENARIO_NAMES:
        return  # load_typed's validation names the bad scenario
    if name != world.scenario:
        world.balls = BallsConfig()
    balls = section.get("balls")
    if not isinstance(balls, dict):
        return
    kind = scenario_kind(name)
    for key, value in balls.items():
        if key != kind and key in BALL_KINDS:
            raise ConfigError(where, f"world.balls.{key}", wrong_section(key, name))
        if key == kind and value is not None and getattr(world.balls, kind) is None:
            setattr(world.balls, kind, default_config(name))


def _same(scenario: Scenario, paths: set[str], where: str) -> None:
    for a, b in SAME:
        va, vb = _get(scenario, a), _get(scenario, b)
        if a in paths and b in paths and va != vb:
            raise ConfigError(where, b, f"is the same setting as {a} ({va!r}); set only one")
        if b in paths and a not in paths:
            _set(scenario, a, copy.deepcopy(vb))
        else:
            _set(scenario, b, copy.deepcopy(va))
