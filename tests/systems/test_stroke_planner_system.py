"""The StrokePlanner system: a request on its input becomes joint commands that reach the hit."""

from __future__ import annotations

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from ttdrake.kinematics.planner import StrokePlanner, StrokeRequest
from ttdrake.kinematics.robot import Q_READY, build_robot_model
from ttdrake.kinematics.trajectory import JointState
from ttdrake.systems.stroke_planner import StrokePlannerSystem

REQUEST = StrokeRequest(
    np.array([-0.2, 0.1, 0.3]), np.array([-5.0, 0.3, 0.5]), np.array([0.1, 0.15, 1.2]), 1.0
)


def test_stroke_planner_system_commands_the_hit():
    model = build_robot_model()
    planner = StrokePlanner(model)
    builder = DiagramBuilder()
    system = builder.AddSystem(StrokePlannerSystem(planner))
    stroke = builder.AddSystem(ConstantVectorSource(REQUEST.as_vector()))
    measured = builder.AddSystem(ConstantVectorSource(Q_READY))
    builder.Connect(stroke.get_output_port(), system.GetInputPort("stroke"))
    builder.Connect(measured.get_output_port(), system.GetInputPort("arm.position_measured"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(REQUEST.t_hit)
    ctx = system.GetMyContextFromRoot(simulator.get_context())
    memory = system.memory(ctx)
    assert memory.plans == 1 and memory.rejections == 0
    q_cmd = system.GetOutputPort("arm.position_commanded").Eval(ctx)
    target = planner.plan(REQUEST, JointState(Q_READY), 0.0).target
    np.testing.assert_allclose(
        model.X_TR(q_cmd).translation(), target.X_TR.translation(), atol=1e-4
    )
