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
worker: it is taken only when the prediction has moved by more than matters to the stroke
(``change_threshold``; or by ``change_sigma`` of its own uncertainty), at most one per
``decision_delay_s``, not once its plan would start in the committed stroke's swing
(``commit_at_swing``, the planner's ``stroke_commit_time``) and not in the last
``stop_before_hit_s`` before the hit; a later decision about a ball moves its action by at most
``max_action_change``. Its plan takes over ``decision_delay_s`` after the prediction it used
(``StrokePlannerSystem(decision_delay_s=...)``), so the simulation is as late as the robot
would be. The first decision of a ball is an early plan that starts the wind-up; later ones
refine it. A request the planner rejects is re-planned at the nearest action it can execute
(``fallback``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from ttdrake.config.controller import SIGMA_FLOOR, STOP_MARGIN_S, ControllerConfig
from ttdrake.estimation.camera_model import StereoRig
from ttdrake.kinematics.planner import StrokePlanner
from ttdrake.learning.aprg import AprgAgent
from ttdrake.systems.aprg_policy import AprgPolicy, DecisionRule
from ttdrake.systems.perception import add_perception
from ttdrake.systems.stroke_planner import StrokePlannerSystem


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


def decision_rule(config: ControllerConfig) -> DecisionRule:
    """The policy's decision rule for a controller configuration."""
    return DecisionRule(
        change_sigma=config.change_sigma,
        min_interval_s=config.decision_delay_s,
        stop_before_hit_s=config.stop_before_hit(),
        hold_action_s=config.hold_action_s,
        sigma_floor=SIGMA_FLOOR,
        change_threshold=(
            None if config.change_threshold is None else tuple(config.change_threshold)
        ),
        max_action_change=(
            None if config.max_action_change is None else tuple(config.max_action_change)
        ),
        commit_lead_s=(
            config.latency.command_latency_s + config.decision_delay_s
            if config.commit_at_swing
            else None
        ),
    )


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
    # each camera's time where the plant exports them (cameras paired in software may expose up
    # to a frame apart: the estimator pairs across the skew), else the pair's
    each = "stereo.capture_times" in names
    capture = None
    if not each and "stereo.capture_time" in names:
        capture = plant.GetOutputPort("stereo.capture_time")
    common = dict(
        params=physics.flight,
        bounce=physics.bounce,
        camera_latency_s=0.0 if (capture is not None or each) else config.latency.camera_latency_s,
        capture_time_port=capture,
        capture_times_port=plant.GetOutputPort("stereo.capture_times") if each else None,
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
            rule=decision_rule(config),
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
        stroke_planner.GetOutputPort("stroke_commit_time"),
        policy.GetInputPort("stroke_commit_time"),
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


__all__ = ["STOP_MARGIN_S", "Controller", "ControllerConfig", "build_controller", "decision_rule"]
