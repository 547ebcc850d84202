"""Worlds that differ from the library's nominal model, for measuring model-driven learning.

The nominal world is the physics the library's constants describe (``PhysicsConfig.named``).
A real robot's world differs from any model: the rubber's restitution and friction, a racket
mount off by a degree, a camera calibration off by a centimetre, drag and Magnus constants, the
table's height. ``WorldMismatch`` says by how much; ``OneStepProblem`` applies it:

- the physics the strokes fly in: the named bounce model with the racket's restitution scaled
  and its friction replaced, drag and Magnus constants scaled (the incoming balls fly in it too);
- the mount: the racket the arm executes is turned by (``mount_alpha``, ``mount_beta``) from
  the commanded action (the agent stores the commanded one, as on the robot);
- the observation: the agent sees the hitting position offset by ``observed_offset`` (a
  calibration error), and the arm aims its racket at what it sees;
- the table: its surface ``table_z`` above z_T = 0 (the scene is the nominal one lifted by it;
  landing points and h are measured on the real surface).

Units SI (m, rad).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ttdrake.physics.bounce import ContactParams, bounce_model
from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.flight import FlightParams


@dataclass(frozen=True)
class WorldMismatch:
    """How the world differs from the nominal model (all zero / one: no difference)."""

    racket_restitution_factor: float = 1.0  # world's racket restitution / nominal
    racket_friction: float | None = None  # world's racket friction (None: nominal)
    mount_alpha: float = 0.0  # rad, executed yaw minus commanded
    mount_beta: float = 0.0  # rad, executed pitch minus commanded
    observed_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m, observed - true position
    drag_factor: float = 1.0  # world's drag constant / nominal
    magnus_factor: float = 1.0  # world's Magnus constant / nominal
    table_z: float = 0.0  # m, the real surface's height in T
    name: str = field(default="custom", compare=False)

    def __post_init__(self) -> None:
        values = (
            self.racket_restitution_factor,
            self.mount_alpha,
            self.mount_beta,
            *self.observed_offset,
            self.drag_factor,
            self.magnus_factor,
            self.table_z,
        )
        if not np.all(np.isfinite(values)) or len(self.observed_offset) != 3:
            raise ValueError(f"WorldMismatch needs finite values and a 3-vector offset: {self}")
        if min(self.racket_restitution_factor, self.drag_factor, self.magnus_factor) < 0.0:
            raise ValueError("WorldMismatch's factors must be >= 0")

    @property
    def offset(self) -> np.ndarray:
        """(3,) m, the observed hitting position minus the true one."""
        return np.asarray(self.observed_offset, dtype=float)

    @property
    def mount(self) -> np.ndarray:
        """(3,) added to a commanded physical action (alpha, beta, speed) to give the executed."""
        return np.array([self.mount_alpha, self.mount_beta, 0.0])

    @property
    def lift(self) -> np.ndarray:
        """(9,) added to a state in the nominal scene to give it in T (the table's height)."""
        out = np.zeros(9)
        out[2] = self.table_z
        return out

    def physics(self, bounce: str, step: float = 1e-3) -> PhysicsConfig:
        """The world's PhysicsConfig: the named bounce model and the library's flight constants,
        changed as this mismatch says."""
        model = bounce_model(bounce)
        friction = self.racket_friction
        racket = ContactParams(
            restitution=model.racket.restitution * self.racket_restitution_factor,
            friction=model.racket.friction if friction is None else friction,
        )
        nominal = FlightParams()
        flight = FlightParams(
            k_drag=nominal.k_drag * self.drag_factor,
            k_magnus=nominal.k_magnus * self.magnus_factor,
            gravity=nominal.gravity,
        )
        return PhysicsConfig(
            flight=flight,
            bounce=replace(model, name=f"{model.name}-{self.name}", racket=racket),
            step=step,
        )


#: The issue's mismatched world (a realistic-bounce world): racket restitution 10 % lower than the
#: library's (0.73 -> 0.657) and its friction 0.3 (0.4 nominal), the mount 1 deg off in beta, the
#: observed hitting position 10 mm off (a calibration error: 8 mm across, 6 mm up), drag +15 %,
#: Magnus -15 %, the table 5 mm above its nominal height.
MISMATCHED = WorldMismatch(
    racket_restitution_factor=0.9,
    racket_friction=0.3,
    mount_beta=float(np.deg2rad(1.0)),
    observed_offset=(0.0, 0.008, 0.006),
    drag_factor=1.15,
    magnus_factor=0.85,
    table_z=0.005,
    name="mismatched",
)

#: Worlds by name (``EnvConfig.mismatch``): "none" is the library's model itself.
WORLDS = {"none": None, "mismatched": MISMATCHED}


def world_mismatch(name: str) -> WorldMismatch | None:
    """The named world's mismatch (None for "nominal"); a clear error for any other name."""
    try:
        return WORLDS[name]
    except KeyError:
        raise ValueError(f"unknown world {name!r}; choose one of {sorted(WORLDS)}") from None
