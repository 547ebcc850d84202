"""The controller's configuration: its models of the world (flight, bounce, latencies), the
stroke planner's settings and the decision timing (SI units).

A plain dataclass of the library, so that a scenario loads it (``controller:`` in
``ttdrake.config.scenario``) without importing the Drake systems; ``ttdrake.systems.controller``
builds the diagram from it and re-exports it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ttdrake.config.latency import LatencyConfig, sim_latency
from ttdrake.kinematics.planner_config import PlannerConfig
from ttdrake.physics.bounce import bounce_model
from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.flight import FlightParams

#: s the last plan has to act before the hit, beyond the command latency and the decision delay:
#: a re-aim of a few millimetres mid-swing still takes A2 (6.9 rad/s^2) about 0.1 s
STOP_MARGIN_S = 0.13
#: floors of the standard deviations in the decision rule's change test (s, m, m/s)
SIGMA_FLOOR = (1e-3, 3e-3, 0.03)


def _optional_triple(name: str, values, bound: str, strict: bool = False) -> list[float] | None:
    """``values`` as 3 floats, each finite and > 0 (``strict``) or >= 0, or None; else a
    ValueError naming the field and ``bound`` (the rule and the units)."""
    if values is None:
        return None
    out = [float(v) for v in values]
    v = np.asarray(out)
    if v.shape != (3,) or not np.all(np.isfinite(v) & ((v > 0.0) if strict else (v >= 0.0))):
        raise ValueError(f"{name} must be None or 3 values {bound}, got {out}")
    return out


@dataclass
class ControllerConfig:
    """The controller's models of the world and its timing (SI units)."""

    model: str = "realistic"  #: the bounce model perception predicts with: "paper" / "realistic"
    flight: FlightParams = field(default_factory=FlightParams)  #: drag, Magnus, gravity
    latency: LatencyConfig = field(default_factory=sim_latency)  #: camera and command
    planner: PlannerConfig = field(default_factory=PlannerConfig)  #: the stroke planner
    goal: list[float] = field(default_factory=lambda: [2.0, 0.0])  #: landing point (m), x_T y_T
    decision_delay_s: float = 0.03  #: the decision worker's budget for act() + plan (s)
    #: decide again when the prediction moved by this many sigma (used without
    #: ``change_threshold``)
    change_sigma: float = 4.0
    #: decide again when the hit time, a hit position or a hit velocity component moved by more
    #: than these (s, m, m/s); None: ``change_sigma`` of the prediction's std. The moves that
    #: change the stroke: 2 x SIGMA_FLOOR gave 13.6 decisions per ball in the closed loop, a
    #: re-plan every 30-40 ms that lost the wind-up; with the EKF's honest noise its velocity
    #: moves by tenths of a m/s between frames, which change the action little
    change_threshold: list[float] | None = field(default_factory=lambda: [0.006, 0.02, 0.5])
    #: a decision this close to the hit keeps the action and re-aims the stroke (s)
    hold_action_s: float = 0.4
    #: no new decision this close to the predicted hit (s); None: the command latency plus the
    #: decision delay plus STOP_MARGIN_S, so that the last plan still has time to act
    stop_before_hit_s: float | None = None
    fallback: bool = True  #: re-plan a rejected request at the nearest executable action
    #: no new decision whose plan would start after the committed stroke's swing has begun
    #: (``AprgPolicy``'s ``stroke_commit_time``); False: decide until ``stop_before_hit_s``
    commit_at_swing: bool = True
    #: a later decision about a ball changes the action in force by at most this much (alpha
    #: rad, beta rad, speed m/s; None: any change): the arm is on its way to that stroke's hit
    #: configuration, and a new decision's far action (the post-optimisation's starts can pick
    #: another optimum for a slightly moved state) needed another, too late
    max_action_change: list[float] | None = field(default_factory=lambda: [0.05, 0.05, 0.15])
    explore: bool = True  #: the agent's warm-up and exploration noise (learning)
    seed: int = 0  #: the policy's exploration draws

    def __post_init__(self) -> None:
        bounce_model(self.model)  # a bad name raises here, with the known names
        self.goal = [float(g) for g in self.goal]
        if len(self.goal) != 2 or not np.all(np.isfinite(self.goal)):
            raise ValueError(f"goal must be 2 finite values (x_T, y_T) in m, got {self.goal}")
        if not (np.isfinite(self.decision_delay_s) and self.decision_delay_s >= 0.0):
            raise ValueError(f"decision_delay_s must be >= 0 s, got {self.decision_delay_s}")
        for name in ("change_sigma", "hold_action_s"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {getattr(self, name)}")
        self.change_threshold = _optional_triple(
            "change_threshold", self.change_threshold, "> 0 (s, m, m/s)", strict=True
        )
        self.max_action_change = _optional_triple(
            "max_action_change", self.max_action_change, ">= 0 (alpha rad, beta rad, speed m/s)"
        )
        stop = self.stop_before_hit_s
        if stop is not None and not (np.isfinite(stop) and stop >= 0.0):
            raise ValueError(f"stop_before_hit_s must be None or >= 0 s, got {stop}")

    def physics(self) -> PhysicsConfig:
        """The controller's model of the ball's physics (for its own predictions)."""
        return PhysicsConfig(flight=self.flight, bounce=bounce_model(self.model))

    def stop_before_hit(self) -> float:
        """s before the predicted hit after which no new decision is taken (see the field)."""
        if self.stop_before_hit_s is not None:
            return self.stop_before_hit_s
        return self.latency.command_latency_s + self.decision_delay_s + STOP_MARGIN_S


__all__ = ["STOP_MARGIN_S", "SIGMA_FLOOR", "ControllerConfig"]
