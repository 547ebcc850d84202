"""The simulated plant: the KR6 with its racket, the ball, the table and two cameras, exporting
the hardware plant's ports.

``build_simulated_plant(config)`` returns a Diagram named "simulated_plant" (and handles to its
parts) whose ports are those of ``ttdrake.hardware.plant.build_hardware_plant``:

========================  ========  ===================================================
port                      kind      content
========================  ========  ===================================================
arm.position_commanded    input     KR6 joint command (rad, 6), sampled every 4 ms
arm.position_measured     output    AIPos (rad, 6)
arm.velocity_estimated    output    from successive AIPos (rad/s, 6)
camera_left.rgb_image     output    ImageRgba8U (``cameras="rendered"``)
camera_right.rgb_image    output    ImageRgba8U (``cameras="rendered"``)
stereo.detections         output    (left, right) Detection lists (``cameras="fast"``)
stereo.capture_time       output    mid-exposure time of the frame shown (s), with
                                    ``export_capture_time`` as on the hardware plant
stereo.capture_times      output    each camera's (2, s): both the same, the simulated cameras
                                    expose together (with ``export_capture_time``)
ball.state_truth          output    the true ball (p_TB, v_TB, w_B: 9), ground truth for
                                    evaluation only: the controller never reads it
========================  ========  ===================================================

With rendered cameras the ports minus ``ball.state_truth`` equal the hardware plant's exactly
(a test keeps them equal). The fast cameras replace the two images by the detections the
detector would have found in them (``systems/sim_cameras.py``): the controller then skips the
detector and triangulates those, which is what makes long runs faster than real time.

Inside (one SceneGraph for everything):

- the arm: :class:`~ttdrake.systems.sim_arm.SimulatedArm` (the RSI command path: driver delay,
  MotionGuard, the controller model the emulator runs, its servo lag; see that module for the
  latency it uses and why) drives the KR6 + racket MultibodyPlant of ``models/``
  (``ttdrake.kinematics.robot.add_robot_model``, with the table, net, floor and pedestal) as
  kinematic geometry (``MultibodyPositionToGeometryPose``): the plant is never integrated, its
  joints are where the controller model puts them;
- the racket: :class:`~ttdrake.systems.sim_arm.RacketKinematics` gives ``BallFlight`` the racket
  frame's pose and spatial velocity at every 1 ms step, from the arm's interpolated joints, and
  ``BallFlight`` meets the ball with the velocity of the blade point it touches: an arm that is
  late, early or off-pose returns the ball worse, or misses it;
- the ball: ``BallFlight`` with the world's physics (``world``: "paper" or "realistic" bounces,
  drag and Magnus); episodes place launches into it (``SimulatedPlant.launch``) and park it
  between balls; a sphere on the SceneGraph follows it;
- the cameras (the rig's poses and intrinsics): rendered by ``RgbdSensor`` (VTK, EGL; the arm
  and racket are in the scene and can hide the ball), with the image effects of
  ``ttdrake.estimation.image_effects`` (blur, distortion, noise, drops), or fast (projected);
  both with the camera latency of ``LatencyConfig`` (rendered: ``RgbdSensorAsync`` when it is
  above 0; it must then stay below one camera period);
- Meshcat, when given: a MeshcatVisualizer on the SceneGraph (arm, racket, table, ball).

The world is a parameter; the controller's own models of it are set in its own config
(``systems/controller.py``), so a mismatch between the two is a choice, not an accident.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    FramePoseVector,
    GeometryFrame,
    GeometryInstance,
    IllustrationProperties,
    MakeRenderEngineVtk,
    Meshcat,
    MeshcatVisualizer,
    PerceptionProperties,
    RenderEngineVtkParams,
    RenderLabel,
    Rgba,
    SceneGraph,
    Sphere,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ZeroOrderHold
from pydrake.systems.rendering import MultibodyPositionToGeometryPose
from pydrake.systems.sensors import RgbdSensor, RgbdSensorAsync

from ttdrake.config.latency import LatencyConfig, sim_latency
from ttdrake.estimation.camera_model import StereoRig, default_stereo_rig
from ttdrake.estimation.image_effects import ImageEffectsConfig, render_margin
from ttdrake.hardware.rsi_guard import GuardConfig
from ttdrake.kinematics.kr6 import Q_READY
from ttdrake.kinematics.robot import X_TK, add_robot_model
from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.table import BALL_RADIUS
from ttdrake.systems.ball_flight import BallFlight
from ttdrake.systems.camera_sim import BALL_RGBA, RENDERER, CameraImageEffects, render_cameras
from ttdrake.systems.sim_arm import RacketKinematics, SimulatedArm
from ttdrake.systems.sim_cameras import FastCameraConfig, FastStereoCameras

CAMERA_MODES = ("fast", "rendered")
#: The simulated plant's ports besides the hardware plant's.
SIM_ONLY_OUTPUTS = ("ball.state_truth",)
#: What the fast cameras export instead of the two images.
FAST_CAMERA_OUTPUTS = ("stereo.detections",)
BALL_LABEL = 10  # render label of the ball


@dataclass
class SimPlantConfig:
    """The simulated world and its sensors (SI units)."""

    world: str = "realistic"  #: the world's bounce model: "paper" or "realistic"
    cameras: str = "fast"  #: "fast" (projected detections) or "rendered" (RgbdSensor images)
    #: the cameras' true poses and intrinsics (None: default_stereo_rig(640, 512), 150 fps)
    rig: StereoRig | None = None
    latency: LatencyConfig = field(default_factory=sim_latency)  #: command and camera
    fast: FastCameraConfig = field(default_factory=FastCameraConfig)  #: the fast cameras' errors
    effects: ImageEffectsConfig = field(default_factory=ImageEffectsConfig)  #: rendered images
    guard: GuardConfig = field(default_factory=GuardConfig)  #: the PC-side RSI guard
    q_start: list[float] = field(default_factory=lambda: Q_READY.tolist())  #: RSI start (rad)
    control_period_s: float = 0.004  #: the RSI cycle (s)
    ball_period_s: float = 1e-3  #: BallFlight's step (s)
    seed: int = 0  #: the cameras' random draws
    export_capture_time: bool = False  #: export stereo.capture_time, as the hardware plant can

    def __post_init__(self) -> None:
        if self.cameras not in CAMERA_MODES:
            raise ValueError(f"cameras must be one of {CAMERA_MODES}, got {self.cameras!r}")
        if self.world not in ("paper", "realistic"):
            raise ValueError(f"world must be 'paper' or 'realistic', got {self.world!r}")

    def resolved_rig(self) -> StereoRig:
        return self.rig if self.rig is not None else default_stereo_rig(640, 512)

    def physics(self) -> PhysicsConfig:
        """The world's physics (BallFlight's)."""
        return PhysicsConfig.named(self.world)


@dataclass
class SimulatedPlant:
    """Handles into the Diagram built by :func:`build_simulated_plant`."""

    diagram: Diagram
    config: SimPlantConfig
    rig: StereoRig
    arm: SimulatedArm
    flight: BallFlight
    racket: RacketKinematics
    plant: MultibodyPlant  #: kinematics and geometry only, never integrated
    scene_graph: SceneGraph
    cameras: LeafSystem | None  #: FastStereoCameras (fast mode)
    visualizer: MeshcatVisualizer | None

    def launch(self, root_context: Context, ball_state: np.ndarray) -> None:
        """Put a ball (p, v, w; frame T) into play now."""
        self.flight.set_ball_state(
            self.flight.GetMyMutableContextFromRoot(root_context), ball_state
        )

    def park(self, root_context: Context) -> None:
        """Take the ball out of play (under the floor, out of view)."""
        self.flight.park(self.flight.GetMyMutableContextFromRoot(root_context))

    def ball_truth(self, root_context: Context) -> np.ndarray:
        """The true ball state now (9), ground truth."""
        ctx = self.flight.GetMyContextFromRoot(root_context)
        return np.array(self.flight.GetOutputPort("ball_state").Eval(ctx))

    def port_names(self) -> tuple[set[str], set[str]]:
        d = self.diagram
        return (
            {d.get_input_port(i).get_name() for i in range(d.num_input_ports())},
            {d.get_output_port(i).get_name() for i in range(d.num_output_ports())},
        )


class BallGeometry(LeafSystem):
    """BallFlight's ``ball_state`` (9) -> the SceneGraph pose of the ball's frame."""

    def __init__(self, frame_id) -> None:
        super().__init__()
        self._fid = frame_id
        self.DeclareVectorInputPort("ball_state", 9)
        self.DeclareAbstractOutputPort(
            "geometry_pose", lambda: AbstractValue.Make(FramePoseVector()), self._calc
        )

    def _calc(self, context: Context, output) -> None:
        poses = output.get_mutable_value()
        poses.clear()
        poses.set_value(self._fid, RigidTransform(self.get_input_port(0).Eval(context)[:3]))


class PairTimes(LeafSystem):
    """``stereo.capture_times`` of cameras that expose together: (t, t) from the pair's
    ``stereo.capture_time`` (the hardware plant's port, for the same estimator wiring)."""

    def __init__(self) -> None:
        super().__init__()
        self._t = self.DeclareVectorInputPort("stereo.capture_time", 1)
        self.DeclareVectorOutputPort(
            "stereo.capture_times",
            2,
            lambda c, out: out.SetFromVector(np.repeat(self._t.Eval(c), 2)),
        )


class ClockOutput(LeafSystem):
    """``stereo.capture_time`` of cameras that render at the context time: the time itself."""

    def __init__(self) -> None:
        super().__init__()
        self.DeclareVectorOutputPort(
            "stereo.capture_time",
            1,
            lambda c, out: out.SetFromVector([c.get_time()]),
            prerequisites_of_calc={self.time_ticket()},
        )


def _add_ball_geometry(builder: DiagramBuilder, sg: SceneGraph, flight: BallFlight) -> None:
    source = sg.RegisterSource("ball_flight")
    fid = sg.RegisterFrame(source, GeometryFrame("ball"))
    gid = sg.RegisterGeometry(
        source, fid, GeometryInstance(RigidTransform(), Sphere(BALL_RADIUS), "ball")
    )
    perception = PerceptionProperties()
    perception.AddProperty("phong", "diffuse", Rgba(*BALL_RGBA))
    perception.AddProperty("label", "id", RenderLabel(BALL_LABEL))
    sg.AssignRole(source, gid, perception)
    illustration = IllustrationProperties()
    illustration.AddProperty("phong", "diffuse", Rgba(*BALL_RGBA))
    sg.AssignRole(source, gid, illustration)
    pose = builder.AddNamedSystem("ball_geometry", BallGeometry(fid))
    builder.Connect(flight.GetOutputPort("ball_state"), pose.get_input_port(0))
    builder.Connect(pose.get_output_port(0), sg.get_source_pose_port(source))


def _add_rendered_cameras(
    builder: DiagramBuilder, sg: SceneGraph, config: SimPlantConfig, rig: StereoRig, truth
) -> dict[str, object]:
    """RgbdSensors (RgbdSensorAsync with a camera latency) + image effects; the image ports."""
    sg.AddRenderer(RENDERER, MakeRenderEngineVtk(RenderEngineVtkParams(backend="EGL")))
    latency = config.latency.camera_latency_s
    period = 1.0 / rig.left.rate_hz
    if not 0.0 <= latency < period:
        raise ValueError(
            f"rendered cameras: camera latency {latency} s must be in [0, one frame {period} s)"
        )
    if latency > 0.0:
        # The image effects need the ball as it was at the capture: sampled at the frame times.
        hold = builder.AddNamedSystem("ball_at_capture", ZeroOrderHold(period, 9))
        builder.Connect(truth, hold.get_input_port())
        truth = hold.get_output_port()
    ports: dict[str, object] = {}
    for i, cam in enumerate(rig.cameras):
        margin = render_margin(cam)
        color, depth = render_cameras(cam, margin)
        X_TC = RigidTransform(RotationMatrix(cam.R_TC), cam.p_TC)
        if latency > 0.0:
            sensor = RgbdSensorAsync(
                sg, sg.world_frame_id(), X_TC, cam.rate_hz, 0.0, latency, color, depth
            )
            image = sensor.GetOutputPort("color_image")
        else:
            sensor = RgbdSensor(sg.world_frame_id(), X_TC, color, depth)
            image = sensor.color_image_output_port()
        builder.AddNamedSystem(f"{cam.name}_sensor", sensor)
        builder.Connect(sg.get_query_output_port(), sensor.query_object_input_port())
        fx = builder.AddNamedSystem(
            f"{cam.name}_effects", CameraImageEffects(cam, margin, config.effects, config.seed, i)
        )
        builder.Connect(image, fx.get_input_port(0))
        builder.Connect(truth, fx.get_input_port(1))
        ports[f"{cam.name}.rgb_image"] = fx.GetOutputPort("rgb_image")
        if i == 0:
            ports["stereo.capture_time"] = (
                sensor.GetOutputPort("image_time") if latency > 0.0 else None
            )
    return ports


def build_simulated_plant(
    config: SimPlantConfig | None = None, meshcat: Meshcat | None = None
) -> SimulatedPlant:
    """The simulated plant of the module docstring."""
    config = config or SimPlantConfig()
    rig = config.resolved_rig()
    builder = DiagramBuilder()
    sg = builder.AddNamedSystem("scene_graph", SceneGraph())
    plant = MultibodyPlant(0.0)
    plant.RegisterAsSourceForSceneGraph(sg)
    cell = add_robot_model(plant, X_TK, with_table=True)
    plant.Finalize()
    to_pose = builder.AddNamedSystem("arm_geometry", MultibodyPositionToGeometryPose(plant))
    builder.Connect(to_pose.get_output_port(), sg.get_source_pose_port(plant.get_source_id()))

    arm = builder.AddNamedSystem(
        "simulated_arm",
        SimulatedArm(
            np.asarray(config.q_start, dtype=float),
            config.control_period_s,
            config.latency,
            config.guard,
        ),
    )
    builder.Connect(arm.GetOutputPort("arm.positions"), to_pose.get_input_port())
    racket = builder.AddNamedSystem(
        "racket_kinematics",
        RacketKinematics(plant, cell.robot, plant.GetFrameByName("racket_centre", cell.racket)),
    )
    builder.Connect(arm.GetOutputPort("arm.joint_state"), racket.get_input_port())
    flight = builder.AddNamedSystem(
        "ball_flight", BallFlight(config.physics(), config.ball_period_s, parked=True)
    )
    builder.Connect(racket.GetOutputPort("racket_pose"), flight.GetInputPort("racket_pose"))
    builder.Connect(racket.GetOutputPort("racket_velocity"), flight.GetInputPort("racket_velocity"))
    _add_ball_geometry(builder, sg, flight)
    truth = flight.GetOutputPort("ball_state")

    builder.ExportInput(arm.GetInputPort("arm.position_commanded"), "arm.position_commanded")
    builder.ExportOutput(arm.GetOutputPort("arm.position_measured"), "arm.position_measured")
    builder.ExportOutput(arm.GetOutputPort("arm.velocity_estimated"), "arm.velocity_estimated")
    cameras = None
    if config.cameras == "fast":
        fast = FastCameraConfig(
            config.fast.pixel_error_rms_px,
            config.fast.drop_probability,
            config.latency.camera_latency_s,
        )
        cameras = builder.AddNamedSystem("fast_cameras", FastStereoCameras(rig, fast, config.seed))
        builder.Connect(truth, cameras.GetInputPort("ball.state_truth"))
        builder.ExportOutput(cameras.GetOutputPort("stereo.detections"), "stereo.detections")
        capture_time = cameras.GetOutputPort("stereo.capture_time")
    else:
        ports = _add_rendered_cameras(builder, sg, config, rig, truth)
        capture_time = ports.pop("stereo.capture_time")
        for name, port in ports.items():
            builder.ExportOutput(port, name)
        if capture_time is None:
            capture_time = builder.AddNamedSystem("capture_clock", ClockOutput()).get_output_port()
    if config.export_capture_time:
        builder.ExportOutput(capture_time, "stereo.capture_time")
        pair = builder.AddNamedSystem("capture_pair", PairTimes())
        builder.Connect(capture_time, pair.get_input_port())
        builder.ExportOutput(pair.get_output_port(), "stereo.capture_times")
    builder.ExportOutput(truth, "ball.state_truth")
    visualizer = None
    if meshcat is not None:
        visualizer = MeshcatVisualizer.AddToBuilder(builder, sg, meshcat)
    diagram = builder.Build()
    diagram.set_name("simulated_plant")
    return SimulatedPlant(
        diagram=diagram,
        config=config,
        rig=rig,
        arm=arm,
        flight=flight,
        racket=racket,
        plant=plant,
        scene_graph=sg,
        cameras=cameras,
        visualizer=visualizer,
    )


__all__ = [
    "CAMERA_MODES",
    "FAST_CAMERA_OUTPUTS",
    "SIM_ONLY_OUTPUTS",
    "SimPlantConfig",
    "SimulatedPlant",
    "build_simulated_plant",
]
