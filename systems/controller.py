"""The controller diagram: perception -> APRG policy -> stroke planner, wired to a plant by port
name only, so the same controller runs against the simulated plant and the RSI hardware.

``build_controller(builder, plant, agent, config)`` adds to ``builder`` (which already holds the
plant, a Diagram with the ports of ARCHITECTURE.md):

- perception (``add_perception``): the detector on ``camera_left.rgb_image`` /
  ``camera_right.rgb_image``, or, on the simulated plant's fast cameras, the triangulator on
  ``stereo.detections``; measurement times from ``stereo.capture_time`` where the plant exports
  it, else the configured camera latency; the tracker and the hit prediction with the
  controller's own flight and bounce model (``ControllerConfig.model``);
- ``AprgPolicy`` on the predictor's ``hit_state`` (the 18-vector, not the estimator's 11-vector
  ``ball_state``) and a goal source;
- ``StrokePlannerSystem`` on the policy's ``stroke``, commanding ``arm.position_commanded`` from
  ``arm.position_measured``, with the command latency of ``ControllerConfig.latency``.

Real-time budget (the design): the frame loop (perception, the hit prediction and the policy's
cheap "is this worth a decision" check) runs every camera frame and must fit in one (6.7 ms at
150 fps). A decision (APRG's act() with its post-optimisation, then the plan) runs in a decision
worker: it is taken only when the prediction has moved by more than its own uncertainty
(``change_sigma``), at most one per ``decision_delay_s``, and not in the last
``stop_before_hit_s`` before the hit; its plan takes over ``decision_delay_s`` after the
prediction it used (``StrokePlannerSystem(decision_delay_s=...)``), so the simulation is as late
as the robot would be. The first decision of a ball is an early plan that starts the wind-up;
later ones refine it. A request the planner rejects is re-planned at the nearest action it can
execute (``fallback``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from ttdrake.estimation.camera_model import StereoRig
from ttdrake.hardware.latency import LatencyConfig
from ttdrake.kinematics.planner import PlannerConfig, StrokePlanner
from ttdrake.learning.aprg import AprgAgent
from ttdrake.physics.bounce import bounce_model
from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.flight import FlightParams
from ttdrake.systems.aprg_policy import AprgPolicy, DecisionRule
from ttdrake.systems.perception import add_perception
from ttdrake.systems.sim_arm import SIM_LATENCY
from ttdrake.systems.stroke_planner import StrokePlannerSystem

#: s the last plan has to act before the hit, beyond the command latency and the decision delay:
#: a re-aim of a few millimetres mid-swing still takes A2 (6.9 rad/s^2) about 0.1 s
STOP_MARGIN_S = 0.13


@dataclass
class ControllerConfig:
    """The controller's models of the world and its timing (SI units)."""

    model: str = "realistic"  #: the bounce model perception predicts with: "paper" / "realistic"
    flight: FlightParams = field(default_factory=FlightParams)  #: drag, Magnus, gravity
    latency: LatencyConfig = field(default_factory=lambda: SIM_LATENCY)  #: camera and command
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    goal: tuple[float, float] = (2.0, 0.0)  #: desired landing point (m), until set per ball
    decision_delay_s: float = 0.03  #: the decision worker's budget for act() + plan (s)
    change_sigma: float = 2.0  #: decide again when the prediction moved by this many sigma
    #: a decision this close to the hit keeps the action and re-aims the stroke (s)
    hold_action_s: float = 0.25
    #: no new decision this close to the predicted hit (s); None: the command latency plus the
    #: decision delay plus STOP_MARGIN_S, so that the last plan still has time to act
    stop_before_hit_s: float | None = None
    fallback: bool = True  #: re-plan a rejected request at the nearest executable action
    explore: bool = True  #: the agent's warm-up and exploration noise (learning)
    seed: int = 0  #: the policy's exploration draws

    def __post_init__(self) -> None:
        bounce_model(self.model)  # a bad name raises here, with the known names
        if not (np.isfinite(self.decision_delay_s) and self.decision_delay_s >= 0.0):
            raise ValueError(f"decision_delay_s must be >= 0 s, got {self.decision_delay_s}")

    def physics(self) -> PhysicsConfig:
        """The controller's model of the ball's physics (for its own predictions)."""
        return PhysicsConfig(flight=self.flight, bounce=bounce_model(self.model))

    def rule(self) -> DecisionRule:
        stop = self.stop_before_hit_s
        if stop is None:
            stop = self.latency.command_latency_s + self.decision_delay_s + STOP_MARGIN_S
        return DecisionRule(
            change_sigma=self.change_sigma,
            min_interval_s=self.decision_delay_s,
            stop_before_hit_s=stop,
            hold_action_s=self.hold_action_s,
            sigma_floor=(1e-3, 3e-3, 0.03),
        )


@dataclass
class Controller:
    """Handles into the systems :func:`build_controller` added."""

    perception: dict
    policy: AprgPolicy
    planner: StrokePlannerSystem
    goal: ConstantVectorSource
    config: ControllerConfig

    def set_goal(self, root_context: Context, goal: np.ndarray) -> None:
        """The landing point (m) the policy aims at from now on."""
        ctx = self.goal.GetMyMutableContextFromRoot(root_context)
        self.goal.get_mutable_source_value(ctx).set_value(np.asarray(goal, dtype=float))

    def clear_logs(self, root_context: Context) -> None:
        """Forget the decisions and plan records (between balls)."""
        self.policy.clear_decisions(self.policy.GetMyMutableContextFromRoot(root_context))
        self.planner.clear_records(self.planner.GetMyMutableContextFromRoot(root_context))


def _outputs(plant: Diagram) -> set[str]:
    return {plant.get_output_port(i).get_name() for i in range(plant.num_output_ports())}


def build_controller(
    builder: DiagramBuilder,
    plant: Diagram,
    agent: AprgAgent,
    rig: StereoRig,
    config: ControllerConfig | None = None,
    planner: StrokePlanner | None = None,
    meter=None,
) -> Controller:
    """Add the controller for ``plant`` (already in ``builder``) and connect it by port names.

    ``rig`` is the controller's camera calibration (the true rig, or a calibrated one).
    ``planner`` may be given to share one StrokePlanner (its robot model) between diagrams.
    """
    config = config or ControllerConfig()
    names = _outputs(plant)
    physics = config.physics()
    capture = plant.GetOutputPort("stereo.capture_time") if "stereo.capture_time" in names else None
    common = dict(
        params=physics.flight,
        bounce=physics.bounce,
        camera_latency_s=0.0 if capture is not None else config.latency.camera_latency_s,
        capture_time_port=capture,
        meter=meter,
    )
    if "stereo.detections" in names:
        perception = add_perception(
            builder, rig, None, detections_port=plant.GetOutputPort("stereo.detections"), **common
        )
    else:
        images = {
            n: plant.GetOutputPort(n) for n in ("camera_left.rgb_image", "camera_right.rgb_image")
        }
        perception = add_perception(builder, rig, images, **common)
    policy = builder.AddNamedSystem(
        "aprg_policy",
        AprgPolicy(
            agent,
            period=1.0 / rig.left.rate_hz,
            explore=config.explore,
            seed=config.seed,
            rule=config.rule(),
            meter=meter,
        ),
    )
    goal = builder.AddNamedSystem("goal", ConstantVectorSource(np.asarray(config.goal, float)))
    stroke_planner = builder.AddNamedSystem(
        "stroke_planner",
        StrokePlannerSystem(
            planner if planner is not None else StrokePlanner(config=config.planner),
            command_latency_s=config.latency.command_latency_s,
            decision_delay_s=config.decision_delay_s,
            fallback=config.fallback,
            meter=meter,
        ),
    )
    hit = perception["hit_predictor"]
    builder.Connect(hit.GetOutputPort("hit_state"), policy.GetInputPort("hit_prediction"))
    builder.Connect(goal.get_output_port(), policy.GetInputPort("goal"))
    builder.Connect(policy.GetOutputPort("stroke"), stroke_planner.GetInputPort("stroke"))
    builder.Connect(
        stroke_planner.GetOutputPort("stroke_executed"), policy.GetInputPort("stroke_executed")
    )
    builder.Connect(
        plant.GetOutputPort("arm.position_measured"),
        stroke_planner.GetInputPort("arm.position_measured"),
    )
    builder.Connect(
        stroke_planner.GetOutputPort("arm.position_commanded"),
        plant.GetInputPort("arm.position_commanded"),
    )
    return Controller(perception, policy, stroke_planner, goal, config)


__all__ = ["Controller", "ControllerConfig", "build_controller"]
