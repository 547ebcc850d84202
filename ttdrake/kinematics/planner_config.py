"""The stroke planner's settings (``ttdrake.kinematics.planner.StrokePlanner``), in a module of
their own so that configurations (``ttdrake.config``) read them without loading the planner."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ttdrake.kinematics.kr6 import NUM_JOINTS, Q_READY
from ttdrake.kinematics.wind_up import check_swing_settings

CONTROL_PERIOD = 0.004  # s, the RSI interpolation cycle (IPO_FAST)


@dataclass
class PlannerConfig:
    """Stroke planner settings. A plain dataclass with list fields, so that scenarios load it
    (``controller.planner``); tuples given to the constructor become lists."""

    control_period: float = CONTROL_PERIOD  # s, command and check grid
    time_scale: float = 1.0  # (0, 1]: slows the whole stroke (first runs on a real robot: 0.1)
    timing_tolerance: float = 1e-6  # s, allowed lateness of the planned hit
    check_collisions: bool = True  # Drake collision queries on every command sample
    # Drake InverseKinematics after the closed form. The closed form is exact to round-off, so
    # by default Drake's solver runs only where it finds no solution inside the limits.
    ik_polish: bool = False
    follow_through: bool = True  # decelerate to rest after the hit (else stop planning there)
    return_to_ready: bool = True  # return to ``q_ready`` after the follow-through
    q_ready: list[float] = field(default_factory=lambda: Q_READY.tolist())  # rad, A1..A6
    # rad/s, largest spin about the face normal allowed at the hit (0: the racket does not
    # rotate at all); see ``hit_joint_velocity_with_normal_spin``.
    max_normal_spin: float = 3.0
    # Segment generator: "ruckig" (``RuckigBackend``, jerk-limited, time-optimal) or "kto"
    # (``ttdrake.kinematics.kto.KtoBackend``, Drake's KinematicTrajectoryOptimization);
    # benchmarks/trajectory_backends.py compares them.
    trajectory_backend: str = "ruckig"
    # deg, blade rolls about the face normal tried, in this order, after the paper's gamma
    # rule (roll 0) fails: the first one whose stroke passes every check is taken. A roll moves
    # the flange on a circle about the blade centre and so the wrist, the arm's configuration
    # and the time the hit needs, but not the ball's bounce (the normal, the contact point and
    # the racket velocity are unchanged). Only the blade-edge margin changes, by at most
    # BLADE_HALF_LENGTH - BLADE_HALF_WIDTH = 5 mm. [] keeps the paper's roll only.
    roll_offsets_deg: list[float] = field(
        default_factory=lambda: [15.0, -15.0, 30.0, -30.0, 45.0, -45.0, 60.0, -60.0]
    )
    # rad, the pose RSI starts from, the centre of the controller's correction window (the KRL
    # program moves the arm to the ready pose before RSI_ON); None plans without the window.
    rsi_start: list[float] | None = field(default_factory=lambda: Q_READY.tolist())
    # rad, half-width of the RSI correction window around ``rsi_start`` (the controller's
    # per-axis correction limit, commonly +-90 deg; hardware/rsi_guard.py clamps to the same).
    rsi_window_rad: float = float(np.deg2rad(90.0))
    # The wind-up stroke (``ttdrake.kinematics.wind_up``): time-optimal to rest at a wind-up
    # pose, hold, swing in T_swing; where it does not fit or fails a check, the single segment
    # stretched to the lead (False: always that segment).
    wind_up: bool = True
    swing_min_s: float = 0.15  # s, T_swing's lower bound
    # s, T_swing's slack over the slowest joint's time from rest to its hit velocity
    swing_margin_s: float = 0.06
    # Share of each joint's acceleration limit the swing may use to bring the wind-up pose
    # nearer the arm (shorter approach, less slack); 0: q_hit - qd_hit T_swing / 2.
    swing_accel_fraction: float = 0.3

    def __post_init__(self):
        self.roll_offsets_deg = [float(r) for r in self.roll_offsets_deg]
        for name in ("q_ready", "rsi_start"):  # only rsi_start may be None
            value = getattr(self, name)
            if value is not None or name == "q_ready":
                value = [float(q) for q in value]
                setattr(self, name, value)
                if len(value) != NUM_JOINTS or not np.all(np.isfinite(value)):
                    raise ValueError(f"{name} {value} must be 6 finite angles (rad)")
        if not 0.0 < self.time_scale <= 1.0:
            raise ValueError(f"time_scale {self.time_scale} outside (0, 1]")
        if self.control_period <= 0.0:
            raise ValueError(f"control_period {self.control_period} s must be positive")
        rolls = np.asarray(self.roll_offsets_deg, dtype=float)
        if not np.all(np.isfinite(rolls)) or np.any(np.abs(rolls) > 180.0) or np.any(rolls == 0):
            raise ValueError(
                f"roll_offsets_deg {self.roll_offsets_deg}: each must be finite, nonzero "
                "(roll 0 is always tried first) and within [-180, 180] deg"
            )
        if not (np.isfinite(self.rsi_window_rad) and 0.0 < self.rsi_window_rad <= np.pi):
            raise ValueError(f"rsi_window_rad {self.rsi_window_rad} outside (0, pi] rad")
        check_swing_settings(self.swing_min_s, self.swing_margin_s, self.swing_accel_fraction)


__all__ = ["CONTROL_PERIOD", "PlannerConfig"]
