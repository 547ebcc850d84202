"""One typed configuration for the physics, and its packing into the compiled engine's vector."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ttdrake.physics import engine
from ttdrake.physics.bounce import PAPER, SHELL_INERTIA_FACTOR, BounceModel, bounce_model
from ttdrake.physics.flight import FlightParams
from ttdrake.physics.racket import BLADE_HALF_LENGTH, BLADE_HALF_WIDTH
from ttdrake.physics.table import BALL_RADIUS, TableGeometry


@dataclass(frozen=True)
class PhysicsConfig:
    """Everything the flight engine needs. Defaults: the paper's simulation with 1 ms steps."""

    flight: FlightParams = field(default_factory=FlightParams)  # drag, Magnus, gravity
    bounce: BounceModel = PAPER  # contact coefficients (bounce.PAPER or bounce.REALISTIC)
    table: TableGeometry = field(default_factory=TableGeometry)  # table and net, frame T
    ball_radius: float = BALL_RADIUS  # m
    blade_half_width: float = BLADE_HALF_WIDTH  # m, blade ellipse along y_R
    blade_half_length: float = BLADE_HALF_LENGTH  # m, blade ellipse along z_R
    step: float = 1e-3  # s, RK4 step
    rest_speed: float = 0.05  # m/s, a table/floor bounce slower than this leaves the ball at rest
    contact_timeout: float = 0.5  # s, a ball that meets no racket plane by then is a miss
    flight_timeout: float = 3.0  # s, a returned ball that never lands by then is "never"

    def __post_init__(self) -> None:
        for name in (
            "ball_radius",
            "blade_half_width",
            "blade_half_length",
            "step",
            "contact_timeout",
            "flight_timeout",
        ):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(f"PhysicsConfig.{name} must be finite and > 0, got {value!r}")
        if not (np.isfinite(self.rest_speed) and self.rest_speed >= 0.0):
            raise ValueError(f"PhysicsConfig.rest_speed must be >= 0, got {self.rest_speed!r}")

    @classmethod
    def named(cls, bounce: str = "paper", **overrides: object) -> PhysicsConfig:
        """A config with the named bounce model ("paper" or "realistic") and overrides."""
        return cls(bounce=bounce_model(bounce), **overrides)

    def param_vector(self) -> np.ndarray:
        """The engine's parameter vector (layout: engine.P_*). The scene engine's table surface
        is z_T = 0 with the net up: a table off that (``TableGeometry.surface_z``,
        ``net_mounted``) is an error here; ``simulate.sample_flight`` flies one ball over it."""
        if not self.table.nominal_surface:
            raise ValueError(
                "the scene engine models the table surface at z_T = 0 with the net up; got "
                f"surface_z = {self.table.surface_z} m, net_mounted = {self.table.net_mounted} "
                "(use ttdrake.physics.simulate.sample_flight for such a table)"
            )
        prm = np.zeros(engine.N_PARAMS)
        prm[engine.P_KD] = self.flight.k_drag
        prm[engine.P_KM] = self.flight.k_magnus
        prm[engine.P_G] = self.flight.gravity
        prm[engine.P_R] = self.ball_radius
        prm[engine.P_TL] = self.table.length
        prm[engine.P_TW] = self.table.width
        prm[engine.P_NETX] = self.table.net_x
        prm[engine.P_NETH] = self.table.net_height
        prm[engine.P_NETY] = self.table.net_half_length
        prm[engine.P_FLOOR] = self.table.floor_z
        prm[engine.P_ET] = self.bounce.table.restitution
        prm[engine.P_MUT] = self.bounce.table.friction
        prm[engine.P_ER] = self.bounce.racket.restitution
        prm[engine.P_MUR] = self.bounce.racket.friction
        prm[engine.P_EN] = self.bounce.net.restitution
        prm[engine.P_MUN] = self.bounce.net.friction
        prm[engine.P_BA] = self.blade_half_width
        prm[engine.P_BB] = self.blade_half_length
        prm[engine.P_K] = SHELL_INERTIA_FACTOR
        prm[engine.P_VREST] = self.rest_speed
        return prm
