"""The one-step learning problem without gymnasium: draw incoming balls, execute strokes.

One episode: the scenario draws an incoming ball at the hitting plane and a goal; the agent sees
the (possibly noisy) hitting state and the goal and picks an action (alpha, beta, racket speed);
the physics executes the (possibly perturbed) stroke on the true ball; the outcome gives the
reward parameters (landing point, height h). Both the gymnasium environment and the learning
loops use this class, so they share one physics path.

Executable strokes (``executable=True``): the robot can only execute what its planner accepts,
and a rejected stroke is a lost ball (ARCHITECTURE.md, the closed loop). Each episode's stroke is
then planned as the closed loop's first plan: from the ready pose at rest (``Q_READY``, where RSI
starts), ``min(plan_lead_s, hit_time)`` before the hit (``hit_time``: the ball's flight from its
launch), at the observed ball, with ``ttdrake.kinematics.executable.nearest_executable``. The
physics executes the action the planner accepted (the request, or the nearest feasible one:
``Results.executed_action``). Where no action is accepted (``Results.accepted`` False) the arm
does not strike: the ball flies on past the hitting plane as a miss does (see ``execute``).
The planner (a Drake model, not picklable) is built on first use, once per problem, and left
out of copies and pickles (rebuilt there on first use).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ttdrake.learning.reward import finite_landing, goal_error, reward
from ttdrake.learning.worlds import WorldMismatch
from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.racket import ALPHA_RANGE, BETA_RANGE, SPEED_RANGE
from ttdrake.physics.stroke import stroke_outcome, stroke_outcome_from_action
from ttdrake.scenarios.noise import NoiseProfile, apply_estimation_noise, executed_racket_state

ACTION_LOW = np.array([ALPHA_RANGE[0], BETA_RANGE[0], SPEED_RANGE[0]])
ACTION_HIGH = np.array([ALPHA_RANGE[1], BETA_RANGE[1], SPEED_RANGE[1]])

# Observation scaling: (value - centre) / scale, so the scenarios' balls fall roughly in [-2, 2].
STATE_CENTRE = np.array([-0.2, 0.0, 0.25, -4.0, 0.0, 0.0, 0.0, 0.0, 0.0])
STATE_SCALE = np.array([0.05, 0.4, 0.15, 1.5, 0.8, 1.5, 60.0, 60.0, 60.0])
GOAL_CENTRE = np.array([2.2, 0.0])
GOAL_SCALE = np.array([0.3, 0.4])

# s, OneStepProblem.plan_lead_s until the closed loop measures it: shorter than the planning
# benchmark's leads for serves (flight time less a 0.10 s prediction delay: 0.53 to 0.79 s), a
# margin for a later first prediction and the planning latency.
DEFAULT_PLAN_LEAD_S = 0.45
LOST_BALL_OFFSET = 10.0  # m, a lost ball's racket stands this far to the side (y_T): a miss


def action_to_physical(a: np.ndarray) -> np.ndarray:
    """Normalised actions [-1, 1]^3 to (alpha rad, beta rad, speed m/s); clipped to the box."""
    a = np.clip(np.asarray(a, dtype=float), -1.0, 1.0)
    return ACTION_LOW + 0.5 * (a + 1.0) * (ACTION_HIGH - ACTION_LOW)


def action_to_normalised(u: np.ndarray) -> np.ndarray:
    """(alpha rad, beta rad, speed m/s) to [-1, 1]^3 (not clipped)."""
    return 2.0 * (np.asarray(u, dtype=float) - ACTION_LOW) / (ACTION_HIGH - ACTION_LOW) - 1.0


def scale_state(hit_state: np.ndarray) -> np.ndarray:
    return (np.asarray(hit_state, dtype=float) - STATE_CENTRE) / STATE_SCALE


def scale_goal(goal: np.ndarray) -> np.ndarray:
    return (np.asarray(goal, dtype=float) - GOAL_CENTRE) / GOAL_SCALE


@dataclass(frozen=True)
class Episodes:
    """N drawn episodes."""

    index: np.ndarray  # (N,) episode numbers
    true_state: np.ndarray  # (N, 9) the ball's real hitting state (frame T)
    observed_state: np.ndarray  # (N, 9) what the agent is told (estimation noise applied)
    goal: np.ndarray  # (N, 2) desired landing point, m
    hit_time: np.ndarray | None = None  # (N,) s from the ball's launch to the hitting plane

    def observation(self) -> np.ndarray:
        """Scaled observation (N, 11): hitting state, then goal."""
        return np.hstack([scale_state(self.observed_state), scale_goal(self.goal)])


@dataclass(frozen=True)
class Results:
    """Outcomes of N executed strokes (metres, SI reward)."""

    landing: np.ndarray  # (N, 2) where the returned ball first crossed the table plane
    height: np.ndarray  # (N,) h, m
    reward: np.ndarray  # (N,) -|g - g_a| - 0.07 h
    goal_error: np.ndarray  # (N,) m; misses with their crossing point, never-landed 1 m
    hit: np.ndarray  # (N,) bool
    returned: np.ndarray  # (N,) bool, landed on the opponent's half
    net: np.ndarray  # (N,) bool
    executed_action: np.ndarray  # (N, 3) physical action as commanded (see ``accepted``)
    # (N,) bool: the stroke was executed. Always True without ``OneStepProblem.executable``;
    # with it, False where the planner accepted no action (a lost ball: executed_action is then
    # the requested action, which nothing executed).
    accepted: np.ndarray | None = None

    @property
    def reward_params(self) -> np.ndarray:
        """(N, 3): landing x, landing y, h, the critic's targets (see ``execute`` for misses)."""
        return np.column_stack([self.landing, self.height])


@dataclass
class OneStepProblem:
    """A scenario, a physics configuration and a noise profile (see module docstring)."""

    scenario: object  # a ttdrake.scenarios Scenario
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    noise: NoiseProfile | None = None  # estimation and execution noise; None for none
    # Plan every stroke and execute what the planner accepts (see the module docstring).
    executable: bool = False
    # s, how long before the hit the closed loop's first plan starts from the ready pose (the
    # ball's flight time caps it); set it from the closed loop's measurement of when its first
    # hit prediction arrives (DEFAULT_PLAN_LEAD_S until then).
    plan_lead_s: float = DEFAULT_PLAN_LEAD_S
    # How the world differs from the library's model (``ttdrake.learning.worlds``; None: it does
    # not). ``physics`` is then the world's (``WorldMismatch.physics``): the agent never sees it.
    world: WorldMismatch | None = None
    _planner: object = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.plan_lead_s) and self.plan_lead_s > 0.0):
            raise ValueError(f"plan_lead_s must be finite and > 0 s, got {self.plan_lead_s!r}")

    def __getstate__(self) -> dict:
        # The planner holds a Drake diagram (not picklable): copies rebuild it on first use.
        state = self.__dict__.copy()
        state["_planner"] = None
        return state

    @property
    def planner(self):
        """The problem's StrokePlanner (default configuration), built on first use."""
        if self._planner is None:
            from ttdrake.kinematics.planner import StrokePlanner  # pydrake: only when planning

            self._planner = StrokePlanner()
        return self._planner

    def sample(self, rng: np.random.Generator, n: int, start_index: int = 0) -> Episodes:
        balls = self.scenario.sample(rng, n, start_index)
        true_state = observed = balls.hit_state
        if self.world is not None:  # the scene lifted by the table's height; a biased camera
            true_state = true_state + self.world.lift
            observed = true_state.copy()
            observed[:, :3] += self.world.offset
        if self.noise is not None:
            observed = apply_estimation_noise(observed, self.noise, rng)
        return Episodes(
            index=np.arange(start_index, start_index + n),
            true_state=true_state,
            observed_state=observed,
            goal=balls.goal,
            hit_time=np.asarray(balls.hit_time, dtype=float),
        )

    def execute(self, episodes: Episodes, action: np.ndarray, rng: np.random.Generator) -> Results:
        """Execute normalised actions (N, 3) in [-1, 1] on the episodes' true balls.

        Misses keep their physical outcome as reward parameters: a ball in the net lands at the
        net, a ball the blade missed lands where it crosses the table plane behind the robot, so
        the critic learns them as the large errors they are. A ball that never lands within the
        flight timeout is given a landing point 1 m beyond the goal (its benchmark error).

        With ``executable``, the planner's accepted action is executed (see the module
        docstring). A lost ball (no action accepted) is a miss with no racket at all: the true
        ball flies on undisturbed from its hitting state (a resting racket 10 m to the side,
        whose plane the ball crosses at once outside the blade: the physics' miss), so its reward
        parameters are those of any miss: the point where it crosses the table-surface plane
        behind the robot (or 1 m beyond the goal if it never does) and h its highest point;
        ``hit`` and ``returned`` are False. The execution-noise draws are made for every episode
        either way, so the generator's stream does not depend on the planner's verdicts.
        """
        action = np.asarray(action, dtype=float).reshape(-1, 3)
        if not np.isfinite(action).all():
            raise ValueError("action has a non-finite entry (NaN or inf)")
        physical = action_to_physical(action)
        goal = episodes.goal
        accepted = np.ones(len(physical), dtype=bool)
        if self.executable:
            physical, accepted = self.plan_strokes(episodes, physical)
        if self.world is None and self.noise is None and accepted.all():
            out = stroke_outcome_from_action(
                episodes.true_state, physical, goal[:, 0], self.physics
            )
            return self._results(out, goal, physical, accepted)
        ball, observed, executed = episodes.true_state, episodes.observed_state, physical
        if self.world is not None:  # in the nominal scene, with the mount's error
            ball, observed = ball - self.world.lift, observed - self.world.lift
            executed = physical + self.world.mount
        # The arm aims at the observed ball (at the true one in a noise-free world) and executes
        # the action with its own errors (none without a noise profile).
        aim = ball if self.world is None and self.noise is None else observed
        p_TR, R_TR, v_TR = executed_racket_state(
            ball,
            executed,
            self.noise or NoiseProfile(),
            rng,
            self.physics.ball_radius,
            observed_state=aim,
        )
        if not accepted.all():
            lost = ~accepted
            p_TR, R_TR, v_TR = p_TR.copy(), R_TR.copy(), v_TR.copy()
            # A resting racket facing +x_T whose plane touches the ball now, its centre far to
            # the side: the ball crosses the plane at once, outside the blade (a miss), and
            # flies on undisturbed.
            offset = np.array([-self.physics.ball_radius, LOST_BALL_OFFSET, 0.0])
            p_TR[lost] = ball[lost, :3] + offset
            R_TR[lost] = np.eye(3)
            v_TR[lost] = 0.0
        out = stroke_outcome(ball, p_TR, R_TR, v_TR, goal[:, 0], self.physics)
        return self._results(out, goal, physical, accepted)

    @staticmethod
    def _results(out, goal: np.ndarray, physical: np.ndarray, accepted: np.ndarray) -> Results:
        """Results from a StrokeOutcome (a never-landing ball put 1 m beyond its goal)."""
        landing = finite_landing(out.landing_point, goal)
        return Results(
            landing=landing,
            height=out.height,
            reward=reward(landing, out.height, goal),
            goal_error=goal_error(landing, goal),
            hit=out.hit,
            returned=out.returned,
            net=out.net,
            executed_action=physical,
            accepted=accepted,
        )

    def plan_strokes(
        self, episodes: Episodes, physical: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Plan each episode's stroke for the physical actions (N, 3): (executed actions (N, 3),
        accepted (N,) bool). The closed loop's first plan: from the ready pose at rest,
        ``min(plan_lead_s, hit_time)`` before the hit, aimed at the observed ball."""
        from ttdrake.kinematics.executable import nearest_executable
        from ttdrake.kinematics.planner import StrokeRequest
        from ttdrake.kinematics.robot import Q_READY
        from ttdrake.kinematics.trajectory import JointState

        if episodes.hit_time is None:
            raise ValueError("executable strokes need the episodes' hit_time (use sample())")
        executed = physical.copy()
        accepted = np.zeros(len(physical), dtype=bool)
        start = JointState(Q_READY)
        for i, state in enumerate(episodes.observed_state):
            t_hit = float(episodes.hit_time[i])
            request = StrokeRequest(state[:3], state[3:6], physical[i], t_hit)
            t_now = t_hit - min(self.plan_lead_s, t_hit)
            plan = nearest_executable(self.planner, request, start, t_now)
            accepted[i] = plan.feasible
            if plan.feasible:
                executed[i] = plan.request.action
        return executed, accepted
