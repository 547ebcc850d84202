"""The closed loop: a plant, the controller, the loggers the episode monitor reads, a Simulator.

``build_simulated_loop`` wires the simulated plant (``systems/sim_plant.py``) and the controller
(``systems/controller.py``) into one Diagram; ``build_hardware_loop`` wires the very same
controller to the hardware plant (``ttdrake.hardware.plant.build_hardware_plant``). Either way
the result is a :class:`ClosedLoop`, which :func:`ttdrake.systems.episodes.run_episodes` drives
ball by ball, unchanged for both plants.

Balls come from a :class:`BallSource`: :class:`ScenarioBalls` launches a scenario's balls into
the simulated plant (each episode's draws from ``numpy.random.default_rng((seed, episode))``,
so a run is reproducible ball by ball); on hardware a ball machine, an opponent or a replayed
video brings them, and the source only says what the goal is.

Loggers (Drake ``VectorLogSink``s, their data in the context, cleared every ball):
``ball.state_truth`` every 1 ms (simulation only; ground truth for evaluation), the arm's
``arm.position_measured`` every 4 ms, the estimator's ``ball_state`` every camera frame.

Between balls, :meth:`ClosedLoop.snapshot` copies the diagram's whole state (its time, discrete
and abstract states; every system is discrete, there is no continuous state) and
:meth:`ClosedLoop.restore` puts it into a freshly built loop of the same configuration: with the
agent's ``state_dict``, that is what ``ttdrake simulate --resume`` needs to go on with the next
ball exactly as the uninterrupted run does (the random draws are keyed by the seed and the
ball or the frame, not carried by generators outside the context).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink

from ttdrake.estimation.camera_model import StereoRig
from ttdrake.kinematics.planner import StrokePlanner
from ttdrake.learning.aprg import AprgAgent
from ttdrake.systems.controller import Controller, ControllerConfig, build_controller
from ttdrake.systems.cpu_meter import CpuMeter
from ttdrake.systems.sim_plant import SimPlantConfig, SimulatedPlant, build_simulated_plant


@dataclass(frozen=True)
class BallDraw:
    """One ball of an episode (SI units, frame T)."""

    index: int  #: the episode
    goal: np.ndarray  #: (2,) desired landing point (m)
    start: np.ndarray | None = None  #: (9,) state put into the simulation (None on hardware)
    hit_time: float = float("nan")  #: s from the start to the hitting plane (NaN: unknown)
    hit_state: np.ndarray | None = None  #: (9,) the scenario's own hitting state (truth)


class BallSource(Protocol):
    """Where a loop's balls come from."""

    def draw(self, index: int) -> BallDraw:
        """The ball of episode ``index`` (deterministic in the index)."""
        ...


class ScenarioBalls:
    """A scenario's balls for the simulated plant: episode i draws from
    ``default_rng((seed, i))`` (``make_scenario(...).sample(rng, 1, start_index=i)``)."""

    def __init__(self, scenario, seed: int) -> None:
        self.scenario = scenario
        self.seed = int(seed)

    def draw(self, index: int) -> BallDraw:
        balls = self.scenario.sample(np.random.default_rng((self.seed, index)), 1, index)
        return BallDraw(
            index=index,
            goal=balls.goal[0].copy(),
            start=balls.start_state[0].copy(),
            hit_time=float(balls.hit_time[0]),
            hit_state=balls.hit_state[0].copy(),
        )


@dataclass
class ClosedLoop:
    """A built closed loop and what the episode monitor needs from it."""

    diagram: Diagram
    simulator: Simulator
    plant_system: Diagram  #: the plant as a subsystem of ``diagram``
    controller: Controller
    rig: StereoRig  #: the controller's camera calibration
    arm_log: VectorLogSink  #: arm.position_measured, every control cycle
    estimate_log: VectorLogSink  #: the estimator's ball_state (11), every camera frame
    truth_log: VectorLogSink | None = None  #: ball.state_truth every 1 ms (simulation only)
    sim: SimulatedPlant | None = None  #: the simulated plant's handles (None on hardware)
    meter: CpuMeter = field(default_factory=CpuMeter)
    meshcat: Meshcat | None = None
    control_period_s: float = 0.004  #: the arm log's period

    @property
    def context(self) -> Context:
        return self.simulator.get_mutable_context()

    @property
    def time(self) -> float:
        return self.context.get_time()

    def snapshot(self) -> dict:
        """The diagram's state now, as plain picklable values (``torch.save`` writes it):
        ``{"time": s, "discrete": [arrays], "abstract": [values]}``. Take it between balls,
        after :meth:`clear_logs` (the plan records and traces of the last ball are not state the
        next ball reads, and they are most of the bytes)."""
        ctx = self.context
        if ctx.num_continuous_states():  # a system added with continuous state is not covered
            raise ValueError(
                f"snapshot: the diagram has {ctx.num_continuous_states()} continuous states"
            )
        abstract = ctx.get_state().get_abstract_state()
        return {
            "time": float(ctx.get_time()),
            "discrete": [
                ctx.get_discrete_state(i).get_value().copy()
                for i in range(ctx.num_discrete_state_groups())
            ],
            "abstract": [
                copy.deepcopy(abstract.get_value(i).get_value())
                for i in range(ctx.num_abstract_states())
            ],
        }

    def restore(self, snapshot: dict) -> None:
        """Put a :meth:`snapshot` into this loop's context and re-initialise the simulator.
        ValueError where it does not fit this diagram (another configuration's snapshot)."""
        ctx = self.context
        discrete, abstract = snapshot["discrete"], snapshot["abstract"]
        sizes = [ctx.get_discrete_state(i).size() for i in range(ctx.num_discrete_state_groups())]
        if [np.size(v) for v in discrete] != sizes or len(abstract) != ctx.num_abstract_states():
            raise ValueError(
                f"the snapshot (discrete sizes {[np.size(v) for v in discrete]}, "
                f"{len(abstract)} abstract states) does not fit this diagram (discrete sizes "
                f"{sizes}, {ctx.num_abstract_states()} abstract states)"
            )
        state = ctx.get_state().get_abstract_state()
        for i, value in enumerate(abstract):
            if type(value) is not type(state.get_value(i).get_value()):
                raise ValueError(
                    f"abstract state {i} of the snapshot is a {type(value).__name__}, this "
                    f"diagram's a {type(state.get_value(i).get_value()).__name__}"
                )
        ctx.SetTime(float(snapshot["time"]))
        for i, value in enumerate(discrete):
            ctx.SetDiscreteState(i, np.asarray(value, dtype=float))
        for i, value in enumerate(abstract):
            ctx.SetAbstractState(i, copy.deepcopy(value))
        self.simulator.Initialize()

    def clear_logs(self) -> None:
        """Empty the loggers, the controller's decision and plan logs and the CPU meter."""
        ctx = self.context
        for log in (self.arm_log, self.estimate_log, self.truth_log):
            if log is not None:
                log.FindMutableLog(ctx).Clear()
        self.controller.clear_logs(ctx)
        self.meter.clear()


def _finish(
    builder: DiagramBuilder,
    plant: Diagram,
    agent: AprgAgent,
    rig: StereoRig,
    controller_config: ControllerConfig,
    planner: StrokePlanner | None,
    with_truth: bool,
    control_period_s: float,
) -> dict:
    meter = CpuMeter()
    controller = build_controller(
        builder, plant, agent, rig, controller_config, planner=planner, meter=meter
    )
    arm_log = LogVectorOutput(
        plant.GetOutputPort("arm.position_measured"), builder, control_period_s
    )
    est = controller.perception["estimator"]
    estimate_log = LogVectorOutput(est.GetOutputPort("ball_state"), builder, 1.0 / rig.left.rate_hz)
    truth_log = None
    if with_truth:
        truth_log = LogVectorOutput(plant.GetOutputPort("ball.state_truth"), builder, 1e-3)
    arm_log.set_name("log_arm_position_measured")
    estimate_log.set_name("log_ball_estimate")
    if truth_log is not None:
        truth_log.set_name("log_ball_state_truth")
    return dict(
        controller=controller,
        arm_log=arm_log,
        estimate_log=estimate_log,
        truth_log=truth_log,
        meter=meter,
    )


def build_simulated_loop(
    agent: AprgAgent,
    plant_config: SimPlantConfig | None = None,
    controller_config: ControllerConfig | None = None,
    controller_rig: StereoRig | None = None,
    meshcat: Meshcat | None = None,
    planner: StrokePlanner | None = None,
) -> ClosedLoop:
    """The controller on the simulated plant. ``controller_rig`` is the calibration the
    controller believes (None: the plant's true rig). Without a ``controller_config`` the
    controller models the world it is in (its bounce model and latencies are the plant's, its
    exploration seed the plant's seed); a mismatch is made by passing one."""
    plant_config = plant_config or SimPlantConfig()
    controller_config = controller_config or ControllerConfig(
        model=plant_config.world, latency=plant_config.latency, seed=plant_config.seed
    )
    sim = build_simulated_plant(plant_config, meshcat=meshcat)
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("simulated_plant", sim.diagram)
    rig = controller_rig if controller_rig is not None else sim.rig
    parts = _finish(
        builder,
        plant,
        agent,
        rig,
        controller_config,
        planner,
        with_truth=True,
        control_period_s=plant_config.control_period_s,
    )
    diagram = builder.Build()
    diagram.set_name("closed_loop")
    simulator = Simulator(diagram)
    simulator.Initialize()
    return ClosedLoop(
        diagram=diagram,
        simulator=simulator,
        plant_system=plant,
        rig=rig,
        sim=sim,
        meshcat=meshcat,
        control_period_s=plant_config.control_period_s,
        **parts,
    )


def build_hardware_loop(
    agent: AprgAgent,
    hardware_plant: Diagram,
    rig: StereoRig,
    controller_config: ControllerConfig,
    planner: StrokePlanner | None = None,
    control_period_s: float = 0.004,
    realtime_rate: float | None = 1.0,
) -> ClosedLoop:
    """The same controller on a hardware plant (``build_hardware_plant``'s Diagram, with its
    drivers started by the caller). ``realtime_rate``: 1.0 on the robot; None with a lock-step
    RSI emulator, which needs no pacing."""
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("hardware_plant", hardware_plant)
    parts = _finish(
        builder,
        plant,
        agent,
        rig,
        controller_config,
        planner,
        with_truth=False,
        control_period_s=control_period_s,
    )
    diagram = builder.Build()
    diagram.set_name("closed_loop")
    simulator = Simulator(diagram)
    if realtime_rate is not None:
        simulator.set_target_realtime_rate(realtime_rate)
    return ClosedLoop(diagram=diagram, simulator=simulator, plant_system=plant, rig=rig, **parts)


__all__ = [
    "BallDraw",
    "BallSource",
    "ClosedLoop",
    "ScenarioBalls",
    "build_hardware_loop",
    "build_simulated_loop",
]
