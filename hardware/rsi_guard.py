"""Per-cycle shaping of RSI axis commands: clamps, step limits, watchdog ramp-down.

:class:`MotionGuard` is the pure, socket-free core of the RSI driver. Once per controller cycle it
turns the latest joint command (rad) into the absolute joint position to send, so it can be tested
cycle by cycle without a network. Its rules, in order:

1. A command is *usable* when it is fresh (younger than ``stale_command_s``), finite, and its
   clamped target keeps the wrist, flange and racket inside the workspace fence. The target is the
   command clamped to the joint position limits and to the correction window around the set point
   at RSI start (``q_start +- correction_window_rad``).
2. ``tracking``: a usable command is passed through with the per-cycle step the joint speed limits
   allow (``v_max * speed_override * dt``). A planned trajectory within the limits is
   reproduced exactly. A command that jumps (a velocity change beyond the acceleration limit,
   times ``jump_factor``, in one cycle) hands over to ``resuming`` instead.
3. ``ramping``: without a usable command (stale, fenced, e-stop, shutdown) the arm decelerates to
   rest along its current direction of motion, all joints stopping together, with each joint's
   deceleration at most ``a_max * speed_override``; a joint that would reach a limit of the
   window before the others stop brakes on its own curve instead, to stop at the limit at the
   latest. Never an instant hold, never a jump.
4. ``resuming``: when usable commands return after a ramp (or at RSI start), the output approaches
   the target with an acceleration-limited tracker (feed-forward of the target velocity plus a
   braking curve) and switches to ``tracking`` once it has landed on the target with a
   velocity the next pass-through step can follow within the acceleration limit.

5. :meth:`MotionGuard.resync` after the controller missed a reply: the output restarts, at rest,
   from the position the controller holds (by the driver's own record of the corrections it
   applied, never from a datagram's ASPos) and resumes from there. Nothing is ever moved to in
   one step: every output differs from the one before within the speed and acceleration limits.

``dt`` is the cycle the step is for: by default ``cycle_s``; the driver passes the controller's
measured cycle (never more than ``cycle_s``), so a controller that cycles faster than configured
does not get steps meant for a longer cycle.

State (``q_out``, ``v_out``, mode) lives in this object; the driver owns one per RSI session.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from ttdrake.hardware.kr6_limits import KR6_LIMITS, JointLimits, WorkspaceFence

TRACKING = "tracking"
RAMPING = "ramping"
RESUMING = "resuming"
HOLDING = "holding"


@dataclass
class GuardConfig:
    """Limits the driver applies on the PC side, on top of the controller's own."""

    cycle_s: float = 0.004  #: controller interpolation cycle (s): 0.004 (IPO_FAST) or 0.012 (IPO)
    speed_override: float = 1.0  #: scales speed and acceleration limits, (0, 1]; low for first runs
    correction_window_rad: float = float(np.deg2rad(90.0))  #: +- window around the start pose (rad)
    stale_command_s: float = 0.02  #: a command older than this is stale (s)
    #: while tracking, a velocity change above jump_factor * a_max * dt in one cycle hands over
    #: to the acceleration-limited resume tracker; 1 keeps every output within a_max (a value
    #: above 1 lets timing jitter through, which the controller then sees as acceleration steps)
    jump_factor: float = 1.0
    fence: WorkspaceFence | None = field(default_factory=WorkspaceFence)  #: None disables it
    limits: JointLimits = field(default_factory=lambda: KR6_LIMITS)

    def __post_init__(self) -> None:
        if not 0.0 < self.speed_override <= 1.0:
            raise ValueError(f"speed_override must be in (0, 1], got {self.speed_override}")
        if not 0.0 < self.correction_window_rad <= np.pi:
            raise ValueError("correction_window_rad must be in (0, pi]")
        if self.cycle_s <= 0.0 or self.stale_command_s <= 0.0:
            raise ValueError("cycle_s and stale_command_s must be positive")
        if self.jump_factor < 1.0:
            raise ValueError("jump_factor must be >= 1")


@dataclass
class GuardCounters:
    """How often each rule changed a command (cycles)."""

    position_clamped: int = 0  #: target clipped to joint limits or correction window
    speed_clamped: int = 0  #: step clipped by the speed limit while tracking
    fence_rejected: int = 0  #: command refused because the target left the workspace fence
    non_finite_rejected: int = 0  #: command refused because it held NaN or inf
    ramp_cycles: int = 0  #: cycles spent ramping down
    ramp_limit_stops: int = 0  #: ramp cut short by a joint limit (a velocity discontinuity)
    jumps_smoothed: int = 0  #: command jumps handed to the acceleration-limited tracker
    resyncs: int = 0  #: restarts from the held position after the controller missed a reply


class MotionGuard:
    """Shapes commanded joint positions (rad) into the positions sent each RSI cycle."""

    def __init__(self, config: GuardConfig, q_start: np.ndarray) -> None:
        self.config = config
        lim = config.limits
        self.q_start = np.array(q_start, dtype=float)
        w = config.correction_window_rad
        self.q_lo = np.maximum(lim.q_min, self.q_start - w)
        self.q_hi = np.minimum(lim.q_max, self.q_start + w)
        self.v_max = lim.v_max * config.speed_override
        self.step_max = self.v_max * config.cycle_s  #: the step limit of a ``cycle_s`` cycle
        self.a_max = lim.a_max * config.speed_override
        self.q_out = self.q_start.copy()
        self.v_out = np.zeros(6)
        self.mode = RESUMING
        self.counters = GuardCounters()
        self._last_target: np.ndarray | None = None
        #: a target the fence admitted and its margin (m): targets closer than the margin allows
        #: need no forward kinematics (see WorkspaceFence.margin)
        self._fenced: tuple[np.ndarray, float] | None = None
        self._reach = config.fence.reach_m() if config.fence is not None else 0.0

    def __deepcopy__(self, memo) -> MotionGuard:
        """A copy that shares the (never modified) config and limits and copies the state: a
        simulated plant copies its guard every 4 ms cycle."""
        other = copy.copy(self)
        other.q_out = self.q_out.copy()
        other.v_out = self.v_out.copy()
        other.counters = copy.copy(self.counters)
        return other

    @property
    def correction(self) -> np.ndarray:
        """Absolute RSI correction for the current output: q_out - q_start (rad)."""
        return self.q_out - self.q_start

    def resync(self, q_held: np.ndarray) -> None:
        """Restart shaping, at rest, from ``q_held`` (rad): where the controller holds the axes.

        Used when the controller missed a reply (its Delay counter rose, or IPOCs are missing):
        it held the last correction it applied while this guard moved on, so the next step must
        be measured from there, from rest, or the controller would see a speed or acceleration
        step. ``q_held`` is the start pose plus that correction, from the driver's own record of
        what it sent (a datagram's ASPos is not trusted: some configurations report the set point
        without the correction, and a forged one could say anything); it is one this guard has
        output before, inside the limits. The guard resumes with its acceleration-limited
        tracker; nothing jumps.
        """
        self.q_out = np.clip(np.asarray(q_held, dtype=float), self.q_lo, self.q_hi)
        self.v_out = np.zeros(6)
        self.counters.resyncs += 1
        if self.mode == TRACKING:
            self.mode = RESUMING

    def target_for(self, command: np.ndarray) -> np.ndarray | None:
        """Clamped target for ``command`` (rad), or None when the command is unusable."""
        # ndarray methods and ufuncs rather than np.all / np.clip: this runs every 4 ms cycle
        command = np.asarray(command, dtype=float)
        if command.shape != (6,) or not np.isfinite(command).all():
            self.counters.non_finite_rejected += 1
            return None
        target = np.minimum(np.maximum(command, self.q_lo), self.q_hi)
        if (target != command).any():
            self.counters.position_clamped += 1
        fence = self.config.fence
        if fence is not None:
            known = self._fenced
            if known is None or self._reach * np.abs(target - known[0]).sum() >= known[1]:
                margin = fence.margin(target)
                if margin < 0.0:
                    self.counters.fence_rejected += 1
                    return None
                self._fenced = (target, margin)
        return target

    def step(
        self, command: np.ndarray | None, usable: bool = True, dt: float | None = None
    ) -> np.ndarray:
        """Advance one cycle and return the joint position to send (rad).

        ``command`` is the latest commanded joint position (rad) or None; ``usable`` is False when
        it is stale or an e-stop / shutdown asks for a stop. ``dt`` is the cycle (s), by default
        ``cycle_s``; the speed and acceleration limits apply to it.
        """
        target = self.target_for(command) if (usable and command is not None) else None
        dt = self.config.cycle_s if dt is None else float(dt)
        if not dt > 0.0:
            raise ValueError(f"dt must be positive, got {dt}")
        if target is None:
            self._last_target = None
            q_new, v_new = self._ramp(dt)
        elif self.mode == TRACKING and self._feasible(target, dt):
            step_max = self.v_max * dt
            wanted = target - self.q_out
            step = np.minimum(np.maximum(wanted, -step_max), step_max)
            if (step != wanted).any():
                self.counters.speed_clamped += 1
            q_new = self.q_out + step
            v_new = step / dt
            self._last_target = target
        else:
            q_new, v_new = self._resume(target, dt)
        self.q_out = np.minimum(np.maximum(q_new, self.q_lo), self.q_hi)
        self.v_out = v_new
        return self.q_out.copy()

    def _feasible(self, target: np.ndarray, dt: float) -> bool:
        """True when passing ``target`` through keeps the velocity change within the
        acceleration limit (times ``jump_factor``; float rounding of a plan exactly at the limit
        is let through)."""
        dv = (target - self.q_out) / dt - self.v_out
        if (np.abs(dv) <= self.config.jump_factor * self.a_max * dt * (1.0 + 1e-9) + 1e-12).all():
            return True
        self.counters.jumps_smoothed += 1
        self.mode = RESUMING
        return False

    def _ramp(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        if self.mode in (TRACKING, RESUMING):
            self.mode = RAMPING
        t_stop = float(np.max(np.abs(self.v_out) / self.a_max))
        if t_stop <= dt:
            self.mode = HOLDING
            v_new = np.zeros(6)
        else:
            self.counters.ramp_cycles += 1
            v_new = self.v_out * (1.0 - dt / t_stop)
            # A joint heading for a limit brakes harder when the common ramp (paced by the
            # slowest joint) would carry it past: on its own braking curve to the limit, at most
            # a_max. Stopping at a limit with speed left is a velocity step.
            a_dt = self.a_max * dt
            ahead = np.where(v_new > 0.0, self.q_hi - self.q_out, self.q_out - self.q_lo)
            cap = a_dt * np.floor(np.sqrt(0.25 + 2.0 * np.maximum(ahead, 0.0) / (a_dt * dt)) - 0.5)
            speed = np.maximum(np.minimum(np.abs(v_new), cap), np.abs(self.v_out) - a_dt)
            v_new = np.sign(v_new) * np.maximum(speed, 0.0)
        q_new = self.q_out + v_new * dt
        outside = (q_new < self.q_lo) | (q_new > self.q_hi)
        if np.any(outside):
            self.counters.ramp_limit_stops += 1
            v_new = np.where(outside, 0.0, v_new)
        return q_new, v_new

    def _resume(self, target: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """One step of the acceleration-limited tracker towards a (moving) target.

        The error is taken relative to the target's own motion (``v_target``), and the speed
        towards it follows the discrete braking curve: the largest speed from which steps of
        ``a_max * dt`` less per cycle stop within the error. When the target can be reached this
        cycle within the acceleration limit, the output lands on it exactly.
        """
        if self.mode in (RAMPING, HOLDING):
            self.mode = RESUMING
        v_target = np.zeros(6) if self._last_target is None else (target - self._last_target) / dt
        self._last_target = target
        v_limit = self.v_max
        a_dt = self.a_max * dt
        e_rel = target - self.q_out - v_target * dt
        # n steps of a_dt less each cycle cover n (n + 1) / 2 * a_dt * dt: the whole-step braking
        # curve (rounded down, so that the last approach can always land within a_dt).
        brake = a_dt * np.floor(np.sqrt(0.25 + 2.0 * np.abs(e_rel) / (a_dt * dt)) - 0.5)
        v_des = np.clip(v_target + np.sign(e_rel) * brake, -v_limit, v_limit)
        v_new = np.clip(v_des, self.v_out - a_dt, self.v_out + a_dt)
        v_land = (target - self.q_out) / dt
        land = (
            (np.abs(v_land - self.v_out) <= a_dt)
            & (np.abs(v_land - v_target) <= a_dt)
            & (np.abs(v_land) <= v_limit)
        )
        v_new = np.where(land, v_land, v_new)
        q_new = np.where(land, target, self.q_out + v_new * dt)
        if np.all(land) and np.all(np.abs(v_new - v_target) <= a_dt):
            self.mode = TRACKING
        return q_new, v_new
