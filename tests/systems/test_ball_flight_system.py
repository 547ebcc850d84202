import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource, VectorLogSink

from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.simulate import fly_to_plane, trajectories
from ttdrake.systems.ball_flight import BallFlight

SERVE = np.array([2.6, 0.2, 0.35, -5.5, -0.3, -0.6, 5.0, 40.0, -10.0])


@pytest.mark.parametrize("bounce", ["paper", "realistic"])
def test_system_trajectory_equals_batch_physics(bounce):
    cfg = PhysicsConfig.named(bounce)
    builder = DiagramBuilder()
    ball = builder.AddSystem(BallFlight(cfg, period=2e-3, initial_state=SERVE))
    log = builder.AddSystem(VectorLogSink(9, 0.01))
    builder.Connect(ball.GetOutputPort("ball_state"), log.get_input_port())
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(1.2)
    data = log.FindLog(sim.get_context()).data().T
    times, batch = trajectories(SERVE, 1.2, 0.01, cfg)
    n = min(len(data), len(times))
    assert n >= 100
    np.testing.assert_allclose(data[:n], batch[:n, 0], rtol=0, atol=1e-12)
    # The serve bounced on both halves on the way (z came back up after touching z = r).
    z = batch[:, 0, 2]
    assert z.min() < 0.03 and z[-1] < 0.5


def test_racket_input_reflects_the_ball():
    cfg = PhysicsConfig()
    builder = DiagramBuilder()
    start = np.array([0.5, 0.0, 0.4, -4.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    ball = builder.AddSystem(BallFlight(cfg, period=1e-3, initial_state=start))
    X_TR = RigidTransform(RotationMatrix(), [-0.2, 0.0, 0.25])
    pose = builder.AddSystem(ConstantValueSource(AbstractValue.Make(X_TR)))
    v_R = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0])  # [w; v]: 1 m/s along +x
    vel = builder.AddSystem(ConstantVectorSource(v_R))
    builder.Connect(pose.get_output_port(), ball.GetInputPort("racket_pose"))
    builder.Connect(vel.get_output_port(), ball.GetInputPort("racket_velocity"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(0.19)  # the ball meets the blade at about 0.175 s
    x = ball.GetOutputPort("ball_state").Eval(ball.GetMyContextFromRoot(sim.get_context()))
    # Paper racket: v_x' = 2 * 1 - v_x(at contact); drag slowed the ball a little before it.
    assert 5.5 < x[3] < 6.0
    assert abs(x[4]) < 1e-12


def test_bad_initial_state_is_rejected():
    with pytest.raises(ValueError, match="non-finite"):
        BallFlight(initial_state=np.full(9, np.nan))
    with pytest.raises(ValueError, match="inside the table"):
        BallFlight(initial_state=np.array([1.0, 0, 0.0, 0, 0, 0, 0, 0, 0]))


class _TurningBlade(LeafSystem):
    """A blade whose centre stays at ``p`` while it turns about its own z_R axis at ``w``
    (rad/s), facing +x_T at ``t_face`` (s): R_TR = Rz(w (t - t_face))."""

    def __init__(self, p: np.ndarray, w: float, t_face: float) -> None:
        super().__init__()
        self._p, self._w, self._t = np.asarray(p, float), float(w), float(t_face)
        self.DeclareAbstractOutputPort(
            "racket_pose",
            lambda: AbstractValue.Make(RigidTransform()),
            lambda c, out: out.set_value(
                RigidTransform(
                    RotationMatrix.MakeZRotation(self._w * (c.get_time() - self._t)), self._p
                )
            ),
        )
        self.DeclareVectorOutputPort(
            "racket_velocity", 6, lambda c, out: out.SetFromVector([0, 0, self._w, 0, 0, 0])
        )


@pytest.mark.parametrize("offset", [0.0, 0.05, -0.06])
def test_turning_blade_hits_with_the_contact_points_velocity(offset):
    """A blade at rest at its centre but turning about its own z_R axis (w = 20 rad/s) meets a
    ball ``offset`` m off-centre along y_R: the point it meets moves along the normal at
    v_n = (w x r) . n = -w * offset (m/s, r = offset y_R, n = x_R). The paper's racket law gives
    the ball v_x' = 2 v_n - v_x at contact: the return depends on where the blade is met (a
    blade whose centre's velocity alone acted would return every one of them alike)."""
    cfg = PhysicsConfig()
    w = 20.0
    start = np.array([0.3, offset, 0.3, -4.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    # When and at what height the ball reaches the blade (its surface at the blade plane
    # x = -0.2): the blade faces +x then and its centre is at that height.
    arrival = fly_to_plane(start, -0.2 + cfg.ball_radius, cfg)
    t_face, z_face = float(arrival.time[0]), float(arrival.state[0, 2])
    builder = DiagramBuilder()
    ball = builder.AddSystem(BallFlight(cfg, period=1e-3, initial_state=start))
    blade = builder.AddSystem(_TurningBlade(np.array([-0.2, 0.0, z_face]), w, t_face))
    log = builder.AddSystem(VectorLogSink(9, 1e-3))
    builder.Connect(blade.GetOutputPort("racket_pose"), ball.GetInputPort("racket_pose"))
    builder.Connect(blade.GetOutputPort("racket_velocity"), ball.GetInputPort("racket_velocity"))
    builder.Connect(ball.GetOutputPort("ball_state"), log.get_input_port())
    sim = Simulator(builder.Build())
    sim.AdvanceTo(0.2)
    data = log.FindLog(sim.get_context()).data().T
    k = int(np.argmax(data[:, 3] > 0.0))  # first sample after the contact
    assert k > 0
    v_in = data[k - 1, 3]  # drag changes v_x by < 0.2 % within one millisecond
    v_n = -w * offset  # (w e_z) x (offset e_y) = -w offset e_x
    # the blade faces within about 0.01 rad of +x at the contact (it meets the ball off-centre
    # a little earlier or later): cos(0.01) ~ 0.99995, and v_y' ~ (2 v_n - 2 v_x) sin(0.01)
    np.testing.assert_allclose(data[k, 3], 2.0 * v_n - v_in, atol=0.02)
    assert abs(data[k, 4]) < 0.15
