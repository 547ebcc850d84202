"""The KR 6 R900 sixx with its racket, the table and the floor, in one MultibodyPlant.

This module is the one place that documents where the robot stands (``X_TK``) and its limits.

Frames (monogram notation):

- T: the table frame of ``ttdrake.physics.table`` (origin at the middle of the robot's end line on
  the surface, x_T towards the opponent, z_T up). The plant's world frame W is T.
- K: the robot's base frame (``base_link`` of models/kr6r900sixx.urdf, KUKA's ROBROOT), on the
  floor. (B is the ball: ``p_TB`` is the ball's position, ``X_TK`` the base's pose.)
- 6: the A6 flange (``link_6``), x_6 the flange normal.
- R: the racket frame (``racket_centre`` of models/racket.sdf), the blade centre with x_R the face
  normal, as in ``ttdrake.physics.racket``. The racket sits on an L-bracket pitched by
  ``RACKET_PITCH`` = 25 deg about y_6: R_6R = Ry(25 deg), p_6R = R_6R (0.03, 0, 0.15) m, so
  the face normal is the flange normal turned 25 deg towards -z_6.

Base pose (choose, FACTS.md leaves it open): the robot stands on a 0.13 m plinth, centred
behind the robot's end line and facing the opponent (x_K = x_T), its A1 axis 0.78 m behind the
end line (0.58 m behind the hitting plane x_T = -0.20 m, ``HIT_PLANE_X``), its base plate
0.63 m below the table surface (the A2 axis 0.23 m below it). The arm works "forearm up": the
upper arm about horizontal, the forearm about vertical, the racket above the wrist on its
L-bracket. Why: the A2 acceleration limit (6.9 rad/s^2, FACTS.md) is the bottleneck. With the
forearm vertical, the racket's speed along x_T comes from A3 (and A1 for balls off the middle),
whose limits are 4.5 times higher; A2 mainly sets the height. An earlier base (A1 0.75 m
behind, plate 0.30 m below the surface, elbow up, forearm pointing down) made A2 carry the
stroke: a 2 m/s stroke needed up to 4 rad/s on A2, more than a second of acceleration with its
wind-up.

How it was chosen: ``benchmarks/base_pose_scan.py`` plans the scenarios' hitting states (100 per
scenario and world, seed 7, not the planning benchmark's seed 0) in two worlds: the paper's
elastic bounces (the scenarios' default physics) and the realistic table (``make_scenario(name,
physics="realistic")``: restitution 0.93 and friction), whose balls arrive lower (the serve's
z_T 5/50/95 percentiles at the hitting plane 0.056/0.092/0.16 m against 0.14/0.20/0.26 m). It
plans with the full planner, including its search over blade rolls about the face normal
(``PlannerConfig.roll_offsets_deg``) and the RSI correction window (+-90 deg) centred on the
candidate ready pose (RSI starts there), and scores a base by the smallest feasible fraction
over the 7 scenarios x 2 worlds plus a tenth of the mean. The previous base (plate 0.55 m below
the surface, ready pose A2 20 deg, A3 -104 deg, tuned on the paper world only) scored 0.79
there: the realistic serve, whose rejected low balls mostly left the RSI window; on that base a
re-tuned ready pose (one 6 deg pass) reached 0.90. A coarse grid
(benchmarks/results/base_pose_scan_coarse.json: x_T -0.72, -0.78, -0.84 m, plate 0.55 to 0.75 m
below the surface in steps of 0.05 m, one 6 deg pass of the ready-pose search; 23 min on one
core) put the best plates 0.60 to 0.65 m below (smallest fraction 0.91-0.95, x_T -0.78 m best at
both; 0.78-0.93 at 0.55 m below); from 0.60 m down the smallest fraction is the paper world's
recorded rallies, which fall as the base goes lower (0.83-0.92 at 0.70 m, 0.75-0.91 at 0.75 m
below): their high balls (z_T above 0.45 m, up to 0.59 m) are the ones mostly rejected, too
late. The refinement (benchmarks/results/base_pose_scan.json: x_T -0.75, -0.78, -0.81 m, plate
0.57, 0.60, 0.63, 0.66 m below, steps of 6, 3 and 1.5 deg per joint from the nearest coarse
base's ready pose; 18 min) gave 0.93-0.95 everywhere, always the paper world's rallies; x_T
-0.78 m, 0.63 m below scored best (objective 1.0486, smallest 0.95; the realistic serve 0.99),
with -0.78 m / 0.60 m and -0.81 m / 0.60 m within 0.0003. On 200 fresh states per scenario and
world (seed 11, benchmarks/results/base_pose_scan_check.json, ready poses as tuned) the three
scored 0.93, 0.92 and 0.94 (-0.81 m / 0.63 m also 0.94), within a 200-ball fraction's spread
(about +-0.02), so the scan's best was kept. The plate stays 0.13 m above the floor (at z_T
-0.76 m).

Earlier scans planned the paper world only. With the roll search but without the RSI window they
had chosen 0.55 m below (plates 0.45 to 0.70 m below;
benchmarks/results/base_pose_scan_fixed_ready.json keeps the ready pose of that time fixed);
without the roll search (x_T -0.65 .. -0.85 m, z_T -0.65 .. -0.10 m with both elbow branches and
an unpitched racket; x_T -0.72 .. -0.84 m, z_T -0.76 .. -0.60 m with the pitched one) the
smallest fraction never rose above 0.81.

Racket pitch (choose): with the face parallel to the flange, a face tilted down by the paper's
beta < -24 deg needs A5 beyond its 120 deg limit with the forearm up, and the only branch left
(elbow down) is too far to reach in time. A scan of the pitch (0, +-25, 32, 40 deg) with the
ready pose re-tuned for each (benchmarks/planning.py's hitting states, uniform actions, paper's
roll only, the base 0.65 m below the surface) gave the smallest feasible fraction over the
scenarios 0.745 at 0 deg, 0.55 at -25, 0.775-0.795 at 25, 0.785 at 32 and 0.765 at 40 deg.

Ready pose (choose): forearm up, racket upright in front of the wrist, 0.04 m behind the
hitting plane and 0.33 m above the surface; A1 at +6 deg (the arm turned a little towards
-y_T, where the recorded rallies' hardest balls come), A2 at 7.9 deg and A3 at -92.3 deg (the
upper arm about horizontal, the forearm about vertical), A4 at -6 deg, A5 at 48.1 deg for the
pitched racket and A6 at -4.5 deg. Tuned with the base pose above by the scan's coordinate
search, with the RSI window centred on it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import Box, Meshcat, MeshcatVisualizer, QueryObject, SceneGraph
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import (
    AddMultibodyPlantSceneGraph,
    CoulombFriction,
    MultibodyPlant,
)
from pydrake.multibody.tree import Frame, JacobianWrtVariable, ModelInstanceIndex
from pydrake.systems.framework import Context, Diagram, DiagramBuilder

from ttdrake.kinematics import kr6
from ttdrake.kinematics.kr6 import (  # noqa: F401 (re-exported: the one KR6 description)
    Q_MAX,
    Q_MIN,
    Q_READY,
    QD_MAX,
    QDD_MAX,
    R_6R,
    RACKET_PITCH,
    p_6R,
    urdf_text,
)
from ttdrake.models import model_path
from ttdrake.physics.table import TABLE_HEIGHT

JOINT_NAMES = ("joint_a1", "joint_a2", "joint_a3", "joint_a4", "joint_a5", "joint_a6")
NUM_JOINTS = len(JOINT_NAMES)

# Joint limits: ``ttdrake.kinematics.kr6`` (Q_MIN, Q_MAX rad, QD_MAX rad/s, QDD_MAX rad/s^2).
# Jerk limits (choose): fifty times the acceleration limit per second, so an acceleration ramps
# from zero to its limit in 20 ms. Finite jerk keeps the 4 ms command stream smooth.
QDDD_MAX = 50.0 * QDD_MAX  # rad/s^3

# Base pose (see the module docstring): A1 axis 0.78 m behind the end line, base plate 0.63 m below
# the table surface on a 0.13 m plinth, facing the opponent.
BASE_X = -0.78  # m, x_T of the A1 axis
BASE_Z = -0.63  # m, z_T of the base plate (the floor is at -TABLE_HEIGHT = -0.76 m)
X_TK = RigidTransform(RotationMatrix(), np.array([BASE_X, 0.0, BASE_Z]))
_CELL_X_TK = X_TK  # the cell's base pose, for the functions whose X_TK argument shadows it
PEDESTAL_SIZE = (0.40, 0.40)  # m, footprint of the pedestal box under the base (x_K, y_K)

# Ready pose (choose, see the module docstring) and the racket frame on the flange, X_6R:
# written once in kinematics/kr6.py, which the RSI emulator and guard import without pydrake.
# add_robot_model welds the racket's centre at X_6R; racket.sdf's own bracket frame agrees (a
# test checks it, for tools that load the file alone).


@dataclass
class RobotModel:
    """The plant (robot, racket, table, floor) and one context to evaluate it in.

    Not thread-safe: every query writes the joint angles into ``plant_context``.
    """

    diagram: Diagram
    plant: MultibodyPlant
    scene_graph: SceneGraph
    robot: ModelInstanceIndex
    diagram_context: Context = field(repr=False)
    plant_context: Context = field(repr=False)
    sg_context: Context = field(repr=False)
    frame_R: Frame = field(repr=False)
    frame_6: Frame = field(repr=False)
    X_TK: RigidTransform = field(repr=False)

    def set_q(self, q: np.ndarray) -> None:
        """Write the joint angles q (rad, A1..A6) into the model's context."""
        self.plant.SetPositions(self.plant_context, self.robot, np.asarray(q, dtype=float))

    def X_TR(self, q: np.ndarray) -> RigidTransform:
        """Racket pose in the table frame at joint angles q (rad)."""
        self.set_q(q)
        return self.frame_R.CalcPoseInWorld(self.plant_context)

    def X_TF(self, q: np.ndarray, frame_name: str) -> RigidTransform:
        """Pose of any named frame of the plant in T at joint angles q (rad)."""
        self.set_q(q)
        return self.plant.GetFrameByName(frame_name).CalcPoseInWorld(self.plant_context)

    def J_TR(self, q: np.ndarray) -> np.ndarray:
        """6 x 6 Jacobian of the racket's spatial velocity in T (rows: w_TR, v_TR) wrt qdot."""
        self.set_q(q)
        world = self.plant.world_frame()
        J = self.plant.CalcJacobianSpatialVelocity(
            self.plant_context, JacobianWrtVariable.kV, self.frame_R, np.zeros(3), world, world
        )
        return J[:, self._v_slice]

    def racket_spatial_velocity(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Racket spatial velocity (w_TR rad/s, v_TR m/s) stacked, shape (6,)."""
        return self.J_TR(q) @ np.asarray(qd, dtype=float)

    def query_object(self, q: np.ndarray) -> QueryObject:
        """SceneGraph's query object with the arm at q (for collision and distance queries)."""
        self.set_q(q)
        return self.scene_graph.get_query_output_port().Eval(self.sg_context)

    def has_collisions(self, q: np.ndarray) -> bool:
        """True if any unfiltered pair of collision geometries overlaps at q."""
        return self.query_object(q).HasCollisions()

    def colliding_pairs(self, q: np.ndarray) -> list[tuple[str, str]]:
        """Names of the bodies in contact at q (for rejection reasons)."""
        query = self.query_object(q)
        inspector = query.inspector()
        pairs = []
        for pen in query.ComputePointPairPenetration():
            a = self.plant.GetBodyFromFrameId(inspector.GetFrameId(pen.id_A)).name()
            b = self.plant.GetBodyFromFrameId(inspector.GetFrameId(pen.id_B)).name()
            pairs.append((a, b))
        return pairs

    @property
    def _v_slice(self) -> slice:
        start = self.plant.GetJointByName(JOINT_NAMES[0], self.robot).velocity_start()
        return slice(start, start + NUM_JOINTS)


def _add_pedestal(plant: MultibodyPlant, X_TK: RigidTransform) -> None:
    """A box from the floor up to the base plate, as world geometry (collision and visual)."""
    height = X_TK.translation()[2] + TABLE_HEIGHT
    if height <= 1e-3:
        return
    box = Box(PEDESTAL_SIZE[0], PEDESTAL_SIZE[1], height)
    X_TP = RigidTransform(X_TK.rotation(), X_TK.translation() - np.array([0.0, 0.0, height / 2]))
    world = plant.world_body()
    plant.RegisterCollisionGeometry(world, X_TP, box, "pedestal", CoulombFriction(0.5, 0.5))
    plant.RegisterVisualGeometry(world, X_TP, box, "pedestal", np.array([0.3, 0.3, 0.3, 1.0]))


@dataclass(frozen=True)
class RobotInstances:
    """What :func:`add_robot_model` added to a plant."""

    robot: ModelInstanceIndex
    racket: ModelInstanceIndex
    table: ModelInstanceIndex | None


def add_robot_model(
    plant: MultibodyPlant, X_TK: RigidTransform | None = None, with_table: bool = True
) -> RobotInstances:
    """Add the KR6 welded at X_TK (None: the cell's base pose, ``kinematics.robot.X_TK``; table
    frame = world), its pedestal, the racket on the flange
    and, with ``with_table``, the table, net and floor (models/table.sdf) to an unfinalised
    ``plant``. The one description of the robot cell: the planner's model, the simulated plant
    and the stroke recordings all build theirs with it."""
    X_TK = _CELL_X_TK if X_TK is None else X_TK
    parser = Parser(plant)
    # the arm's joints from the one description (kinematics/kr6.py), the rest from the file
    (robot,) = parser.AddModelsFromString(urdf_text(model_path("kr6r900sixx.urdf")), "urdf")
    (racket,) = parser.AddModels(str(model_path("racket.sdf")))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base_link", robot), X_TK)
    _add_pedestal(plant, X_TK)
    # The racket's centre at the description's mount X_6R (kinematics/kr6.py, read now): the
    # SDF gives the racket's shape about that frame, the mount comes from the one source.
    X_6R = RigidTransform(RotationMatrix(kr6.R_6R), kr6.p_6R)
    plant.WeldFrames(
        plant.GetFrameByName("link_6", robot), plant.GetFrameByName("racket_centre", racket), X_6R
    )
    table = None
    if with_table:
        (table,) = parser.AddModels(str(model_path("table.sdf")))
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("table", table))
    return RobotInstances(robot=robot, racket=racket, table=table)


def build_robot_model(
    X_TK: RigidTransform | None = None, with_table: bool = True, meshcat: Meshcat | None = None
) -> RobotModel:
    """Parse the KR6, weld its base at X_TK (None: the cell's base pose; table frame = world)
    and the racket on the flange.

    ``with_table`` adds the table, the net and the floor (models/table.sdf), welded with the
    table's model frame at the world origin. With ``meshcat``, a MeshcatVisualizer shows the
    plant's illustration geometry there (publish with ``diagram.ForcedPublish``).
    """
    X_TK = _CELL_X_TK if X_TK is None else X_TK
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
    added = add_robot_model(plant, X_TK, with_table)
    plant.Finalize()
    if meshcat is not None:
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)
    diagram = builder.Build()
    diagram_context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(diagram_context)
    sg_context = scene_graph.GetMyContextFromRoot(diagram_context)
    model = RobotModel(
        diagram=diagram,
        plant=plant,
        scene_graph=scene_graph,
        robot=added.robot,
        diagram_context=diagram_context,
        plant_context=plant_context,
        sg_context=sg_context,
        frame_R=plant.GetFrameByName("racket_centre", added.racket),
        frame_6=plant.GetFrameByName("link_6", added.robot),
        X_TK=X_TK,
    )
    model.set_q(Q_READY)
    return model
