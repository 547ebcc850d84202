"""Re-planning at the nearest executable action: a rejected stroke becomes the closest one the
arm can do, so the policy's request is not a lost ball.

A stroke request fixes the racket's pose (alpha, beta, the ball) and its speed along x_T at the
hit. The planner rejects it when the arm cannot get there in the time left ("too late", mostly:
a fast stroke needs a long wind-up), when the pose is out of reach or its configuration leaves
the RSI window, or when a limit or a collision gets in the way. ``nearest_executable`` searches
the action closest to the request that the planner accepts:

1. the racket speed, with alpha and beta kept: the main lever (a slower stroke needs less
   wind-up and less time). Feasibility is not monotone in the speed: a moderate speed along the
   arm's direction of travel can reach the hit sooner than stopping there (speed 0), so the
   feasible speeds form an interval that need not start at 0. Speeds on a grid of
   ``speed_step`` around the request are screened nearest first (lower before higher at equal
   distance); the first that passes is refined by bisection against its failing neighbour
   towards the request to ``speed_tol``, then planned in full.
2. only where no speed passes (or the pose itself is rejected: unreachable, or a hit
   configuration outside the RSI window, which no speed changes): alpha and beta pulled towards
   the neutral face by fractions ``ANGLE_PULLS`` of the way, smallest pull first, each with the
   speed search of step 1. The neutral face is the racket's face at the planner's ready pose
   (alpha -6.0, beta 5.3 deg for the shipped pose): the face the arm holds at rest and starts
   every stroke from, so pulling towards it shortens the wrist's travel (A4-A6, the RSI window's
   usual culprits) and favours the ready pose's IK branch. It is close to the paper's square
   face (0, 0), which would serve as well.

Cost: a screen (``StrokePlanner.screen_hit``: IK, hit velocity and the segment to the hit over
the roll search) stops where ``plan`` would build the follow-through and the return and run the
4 ms checks, and the planner remembers its IK solutions, which do not depend on the speed, so a
speed search solves each pose once. ``max_plans`` bounds the full plans (the first one included),
``max_screens`` the screens. Measured on 200 realistic-bounce serves with robot noise, actions at
1.6-2 m/s (alpha, beta within half their range), planned 0.45 s before the hit: 0.265 of the
requests were accepted as asked and 0.975 after the search (the rest: the RSI window at every
face tried); a search took 2.0 full plans and 8.5 screens on average (at most 2 and 32), 21 ms
median and 33 ms p95 of CPU time on one core of this VM (shared with other jobs), the speed
lowered by 0.37 m/s median, the angles changed in 5 of 147 searches (by at most 5 deg).

The search returns the accepted plan, whose ``request.action`` is the action it executes, or the
first plan's rejection when no action within the budget is accepted.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from ttdrake.kinematics.planner import HitScreen, StrokePlan, StrokePlanner, StrokeRequest
from ttdrake.kinematics.trajectory import JointState
from ttdrake.physics.racket import ALPHA_RANGE, BETA_RANGE, SPEED_RANGE

SPEED_TOL = 0.02  # m/s, bisection tolerance of the racket speed
SPEED_STEP = 0.25  # m/s, grid of screened speeds around the request
ANGLE_PULLS = (0.25, 0.5, 0.75, 1.0)  # fractions of the way to the neutral face
MAX_SCREENS = 32  # screens per search (each about 2-3 ms)

# Rejections that no action changes: a request outside the action box is the caller's error,
# and a hit time in the past stays there.
_HOPELESS = ("alpha ", "beta ", "racket speed ", "hit time already passed")


@dataclass(frozen=True)
class ExecutableSearch:
    """``search_executable``'s result: the plan and what the search cost."""

    plan: StrokePlan  # accepted (its request holds the executed action) or the first rejection
    plans: int  # full ``StrokePlanner.plan`` calls, the first included
    screens: int  # ``StrokePlanner.screen_hit`` calls
    seconds: float  # wall-clock time of the whole search


def neutral_face(planner: StrokePlanner) -> tuple[float, float]:
    """(alpha, beta) in rad of the racket's face at the planner's ready pose, in the box."""
    n = planner.model.X_TR(planner.q_ready).rotation().matrix()[:, 0]
    alpha = float(np.clip(np.arctan2(n[1], n[0]), *ALPHA_RANGE))
    beta = float(np.clip(np.arcsin(np.clip(n[2], -1.0, 1.0)), *BETA_RANGE))
    return alpha, beta


def nearest_executable(
    planner: StrokePlanner,
    request: StrokeRequest,
    start: JointState,
    t_now: float,
    q_guess: np.ndarray | None = None,
    max_plans: int = 6,
) -> StrokePlan:
    """Plan ``request``; if it is rejected, plan the nearest action the planner accepts.

    Same arguments as ``StrokePlanner.plan`` (start state, clock time t_now in s, IK warm
    start). See the module docstring for the search. Returns the accepted plan, whose
    ``request.action`` is the executed action (the request itself when it was accepted), or
    the first rejection with its reason when no action within ``max_plans`` full plans (and
    ``MAX_SCREENS`` screens) is accepted.
    """
    return search_executable(planner, request, start, t_now, q_guess, max_plans).plan


def search_executable(
    planner: StrokePlanner,
    request: StrokeRequest,
    start: JointState,
    t_now: float,
    q_guess: np.ndarray | None = None,
    max_plans: int = 6,
    max_screens: int = MAX_SCREENS,
    speed_tol: float = SPEED_TOL,
    speed_step: float = SPEED_STEP,
) -> ExecutableSearch:
    """``nearest_executable`` with its budget and resolution exposed, and its cost counted."""
    if max_plans < 1 or max_screens < 0:
        raise ValueError(f"max_plans {max_plans} must be >= 1 and max_screens {max_screens} >= 0")
    if not (speed_tol > 0.0 and speed_step > speed_tol):
        raise ValueError(f"need 0 < speed_tol ({speed_tol}) < speed_step ({speed_step}) m/s")
    search = _Search(planner, request, start, t_now, q_guess, max_plans, max_screens, speed_tol)
    tic = time.perf_counter()
    first = search.plan(request)
    plan = first
    if not first.feasible and not first.reason.startswith(_HOPELESS):
        found = search.run(first, speed_step)
        plan = found if found is not None else first
    return ExecutableSearch(plan, search.plans, search.screens, time.perf_counter() - tic)


class _Search:
    """One search's state: the fixed request data and the budget spent."""

    def __init__(self, planner, request, start, t_now, q_guess, max_plans, max_screens, tol):
        self.planner = planner
        self.request = request
        self.start = start
        self.t_now = t_now
        self.q_guess = q_guess
        self.max_plans = max_plans
        self.max_screens = max_screens
        self.tol = tol
        self.plans = 0
        self.screens = 0

    def with_action(self, alpha: float, beta: float, speed: float) -> StrokeRequest:
        return replace(self.request, action=np.array([alpha, beta, speed], dtype=float))

    def plan(self, request: StrokeRequest) -> StrokePlan:
        self.plans += 1
        return self.planner.plan(request, self.start, self.t_now, self.q_guess)

    def screen(self, alpha: float, beta: float, speed: float) -> HitScreen:
        self.screens += 1
        return self.planner.screen_hit(
            self.with_action(alpha, beta, speed), self.start, self.t_now, self.q_guess
        )

    def out_of_budget(self) -> bool:
        return self.plans >= self.max_plans or self.screens >= self.max_screens

    def run(self, first: StrokePlan, step: float) -> StrokePlan | None:
        """Speeds at the requested angles, then angles pulled towards the neutral face."""
        alpha, beta, speed = (float(v) for v in self.request.action)
        if not first.pose_rejected:
            found = self.speeds(alpha, beta, speed, step, requested_failed=True)
            if found is not None:
                return found
        a0, b0 = neutral_face(self.planner)
        if np.hypot(a0 - alpha, b0 - beta) < 1e-9:
            return None
        for t in ANGLE_PULLS:
            if self.out_of_budget():
                return None
            a, b = alpha + t * (a0 - alpha), beta + t * (b0 - beta)
            found = self.speeds(a, b, speed, step, requested_failed=False)
            if found is not None:
                return found
        return None

    def speeds(
        self, alpha: float, beta: float, s_req: float, step: float, requested_failed: bool
    ) -> StrokePlan | None:
        """The accepted plan at the speed nearest ``s_req`` (m/s) for these angles, or None.

        ``requested_failed``: s_req itself is known to be rejected (the first plan).
        """
        lo, hi = SPEED_RANGE
        below = [s_req - k * step for k in range(1, int((s_req - lo) / step) + 1)]
        above = [s_req + k * step for k in range(1, int((hi - s_req) / step) + 1)]
        if s_req - lo > 1e-9 and (not below or below[-1] - lo > 1e-9):
            below.append(lo)
        if hi - s_req > 1e-9 and (not above or hi - above[-1] > 1e-9):
            above.append(hi)
        # Nearest first; at equal distance the lower speed (the usual cure for "too late").
        order = sorted(
            [(s, s_req if i == 0 else below[i - 1]) for i, s in enumerate(below)]
            + [(s, s_req if i == 0 else above[i - 1]) for i, s in enumerate(above)],
            key=lambda c: (abs(c[0] - s_req), c[0]),
        )
        if not requested_failed:
            order.insert(0, (s_req, s_req))
        for speed, failing in order:
            if self.out_of_budget():
                return None
            verdict = self.screen(alpha, beta, speed)
            if not verdict.passed:
                if verdict.pose_rejected:
                    return None  # the pose itself: no speed helps at these angles
                continue
            passing = speed
            # Bisection between the passing speed and its failing neighbour towards s_req.
            while abs(failing - passing) > self.tol and self.screens < self.max_screens:
                mid = 0.5 * (passing + failing)
                if self.screen(alpha, beta, mid).passed:
                    passing = mid
                else:
                    failing = mid
            plan = self.plan(self.with_action(alpha, beta, passing))
            if plan.feasible:
                return plan
        return None


__all__ = [
    "ANGLE_PULLS",
    "ExecutableSearch",
    "MAX_SCREENS",
    "SPEED_STEP",
    "SPEED_TOL",
    "nearest_executable",
    "neutral_face",
    "search_executable",
]
