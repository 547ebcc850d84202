"""Noise profiles: estimation noise on the observed hitting state, execution noise on the racket.

The paper's simulation has none (profile "none"). On the real robot two things scatter a fixed
action's landing points beyond what the incoming balls' own variation does:

- estimation: the robot acts on a predicted hitting state, not the true one. The observed state
  is the true one plus independent Gaussian errors on position (m), velocity (m/s) and spin
  (rad/s), per axis of frame T. With a fixed action it matters through the racket placement
  (the blade is put at the observed ball position) and the roll rule gamma = -0.1 v_y (observed);
  a learnt policy also sees it as a wrong input.
- execution: the arm does not realise the commanded stroke exactly. Gaussian errors on alpha and
  beta (rad), on the racket speed (m/s), and on the blade position at the hitting instant along
  the face normal (m; a timing error) and in the blade plane (m; off-centre contact, which only
  matters at the blade's edge).

Profile "robot" is calibrated on the paper's system-noise experiment (FACTS.md: a fixed ball
machine, a fixed action, 200 balls, landing points 123.9 mm from their centre on average); see
``benchmarks/system_noise.py`` and ``benchmarks/results/system_noise.json`` for the calibration
run and the measured figures.

A normal offset that would put the blade into the ball at the hitting instant (the arm is early)
is clipped to contact at that instant: the ball meets the blade where it is, a few milliseconds
of flight earlier than modelled.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from ttdrake.config.loader import load_typed
from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.racket import racket_state_at_hit
from ttdrake.physics.stroke import StrokeOutcome, stroke_outcome
from ttdrake.physics.validate import as_batch


@dataclass
class NoiseProfile:
    """Standard deviations of independent Gaussian errors (all >= 0; frame T per axis)."""

    position_std: float = 0.0  # m, estimated hitting position, each axis
    velocity_std: float = 0.0  # m/s, estimated hitting velocity, each axis
    spin_std: float = 0.0  # rad/s, estimated spin, each axis
    angle_std: float = 0.0  # rad, executed alpha and beta, each
    speed_std: float = 0.0  # m/s, executed racket speed along x_T
    racket_normal_std: float = 0.0  # m, blade position along its normal at the hitting instant
    racket_inplane_std: float = 0.0  # m, blade position in its plane, each in-plane axis

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"NoiseProfile.{f.name} must be finite and >= 0, got {value!r}")

    @property
    def is_zero(self) -> bool:
        return all(getattr(self, f.name) == 0.0 for f in fields(self))


# Estimation errors of the robot profile: a little worse than the perception benchmark's medians
# on rendered sequences (hit position 2.0 mm, velocity 0.019 m/s, spin 5.5 rad/s; README), since
# the real cameras and the early predictions the arm commits to are worse than ideal renders.
ROBOT_POSITION_STD = 0.003  # m
ROBOT_VELOCITY_STD = 0.05  # m/s
ROBOT_SPIN_STD = 10.0  # rad/s
ROBOT_RACKET_POSITION_STD = 0.003  # m, blade position along the normal and in-plane
# Execution errors per unit of scale: alpha and beta 1 deg, racket speed 0.05 m/s. The scale is
# the one free parameter of the calibration (benchmarks/system_noise.py --calibrate).
ANGLE_STD_PER_SCALE = float(np.deg2rad(1.0))  # rad
SPEED_STD_PER_SCALE = 0.05  # m/s
ROBOT_EXECUTION_SCALE = 0.715  # calibrated: machine_fixed fixed-action spread 123.9 mm


def robot_profile(execution_scale: float = ROBOT_EXECUTION_SCALE) -> NoiseProfile:
    """The robot profile with its execution errors (angles, racket speed) scaled."""
    return NoiseProfile(
        position_std=ROBOT_POSITION_STD,
        velocity_std=ROBOT_VELOCITY_STD,
        spin_std=ROBOT_SPIN_STD,
        angle_std=ANGLE_STD_PER_SCALE * execution_scale,
        speed_std=SPEED_STD_PER_SCALE * execution_scale,
        racket_normal_std=ROBOT_RACKET_POSITION_STD,
        racket_inplane_std=ROBOT_RACKET_POSITION_STD,
    )


ROBOT = robot_profile()

NOISE_PROFILES: dict[str, NoiseProfile] = {"none": NoiseProfile(), "robot": ROBOT}


def noise_profile(name: str, **overrides: float) -> NoiseProfile:
    """A copy of the named profile ("none" or "robot") with field overrides, read by the typed
    configuration loader: an unknown field or a bad value is a ``ConfigError`` (a ValueError)
    naming it."""
    if name not in NOISE_PROFILES:
        raise ValueError(f"unknown noise profile {name!r}; known: {sorted(NOISE_PROFILES)}")
    if not overrides:
        return replace(NOISE_PROFILES[name])
    return load_typed(
        NoiseProfile, overrides, defaults=NOISE_PROFILES[name], where=f"noise profile {name!r}"
    )


def apply_estimation_noise(
    hit_state: np.ndarray, profile: NoiseProfile, rng: np.random.Generator
) -> np.ndarray:
    """The observed hitting states (N, 9): true p_TB, v_TB, w_B plus Gaussian errors."""
    s = as_batch("hit state", hit_state, 9)
    std = np.repeat([profile.position_std, profile.velocity_std, profile.spin_std], 3)
    if not std.any():
        return s.copy()
    return s + rng.standard_normal(s.shape) * std


def apply_execution_noise(
    action: np.ndarray, profile: NoiseProfile, rng: np.random.Generator
) -> np.ndarray:
    """The executed actions (N, 3): alpha, beta (rad) and speed (m/s) plus Gaussian errors.

    Not clipped to the action box: the arm's error is not bounded by the command's range.
    """
    a = np.atleast_2d(np.asarray(action, dtype=float))
    if a.shape[-1] != 3:
        raise ValueError(f"action must have shape (N, 3), got {a.shape}")
    std = np.array([profile.angle_std, profile.angle_std, profile.speed_std])
    if not std.any():
        return a.copy()
    return a + rng.standard_normal(a.shape) * std


def executed_racket_state(
    hit_state: np.ndarray,
    action: np.ndarray,
    profile: NoiseProfile,
    rng: np.random.Generator,
    ball_radius: float,
    observed_state: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The racket the arm actually realises at the hitting instant: (p_TR, R_TR, v_TR).

    The robot aims at ``observed_state`` (the true ``hit_state`` when None): the blade is planned
    one ball radius behind the observed ball with the gamma rule on the observed v_y
    (``racket_state_at_hit``), then executed with this profile's execution noise (the action's
    angles and speed, the blade's position along its normal and in its plane). A blade that would
    overlap the true ball is moved back along its normal to touching. All (N, ...) arrays in T.
    Do not also call ``apply_execution_noise`` on the action: this applies it.
    """
    true = as_batch("hit state", hit_state, 9)
    n = true.shape[0]
    aim = true if observed_state is None else as_batch("observed state", observed_state, 9, n)
    fixed = np.broadcast_to(np.asarray(action, dtype=float), (n, 3))
    executed = apply_execution_noise(as_batch("action", fixed, 3, n), profile, rng)
    p_TR, R_TR, v_TR = racket_state_at_hit(aim[:, :3], aim[:, 3:6], executed, ball_radius)
    if profile.racket_normal_std or profile.racket_inplane_std:
        e = rng.standard_normal((n, 3)) * np.array(
            [profile.racket_normal_std, profile.racket_inplane_std, profile.racket_inplane_std]
        )
        p_TR = p_TR + np.einsum("nij,nj->ni", R_TR, e)
    normal = R_TR[:, :, 0]
    gap = np.einsum("ni,ni->n", true[:, :3] - p_TR, normal) - ball_radius
    p_TR = p_TR + np.minimum(gap, 0.0)[:, None] * normal
    return p_TR, R_TR, v_TR


def noisy_stroke_outcome(
    hit_state: np.ndarray,
    action: np.ndarray,
    goal_x: np.ndarray | float,
    config: PhysicsConfig,
    profile: NoiseProfile,
    rng: np.random.Generator,
) -> tuple[StrokeOutcome, np.ndarray]:
    """Strokes with a fixed or policy ``action`` under ``profile``: (outcome, observed states).

    The action is taken as given (a policy would compute it from the observed states returned
    here; for that, draw the observation with ``apply_estimation_noise`` first and pass the
    observation to ``executed_racket_state`` directly). The observed states drawn here are the
    ones the racket was aimed at.
    """
    true = as_batch("hit state", hit_state, 9)
    observed = apply_estimation_noise(true, profile, rng)
    p_TR, R_TR, v_TR = executed_racket_state(
        true, action, profile, rng, config.ball_radius, observed_state=observed
    )
    return stroke_outcome(true, p_TR, R_TR, v_TR, goal_x, config), observed
