"""Gymnasium environment: one table-tennis stroke per episode.

## Description
An incoming ball (from a scenario: serve, I/V/X play, ball machines, recorded rallies) arrives
at the robot's hitting plane x_T = -0.20 m. The agent sees its hitting state and the goal and
chooses the racket's orientation and speed; the stroke is simulated (drag, Magnus, the chosen
bounce model) to the returned ball's first landing. The episode ends after that one step.

## Action space: Box(-1, 1, (3,), float32), mapped linearly to the paper's ranges
| index | action | range |
|---|---|---|
| 0 | alpha: racket yaw (turns the normal to +y) | [-20, 20] deg |
| 1 | beta: racket pitch (tilts the normal up) | [-30, 30] deg |
| 2 | racket speed along +x_T | [0, 2] m/s |
gamma = -0.1 rad/(m/s) * v_y of the ball (the paper's rule), not an action.

## Observation space: Box(-10, 10, (11,), float32), scaled (ttdrake.learning.problem)
| index | observation | unit before scaling |
|---|---|---|
| 0-2 | ball position at hitting, p_TB | m |
| 3-5 | ball velocity at hitting, v_TB | m/s |
| 6-8 | ball spin, w_B | rad/s |
| 9-10 | goal (x_T, y_T) | m |

## Reward
The paper's reward in SI units: -|g_d - g_a| - 0.07 h (metres), with g_a where the returned ball
first crosses the table-surface plane (a ball in the net lands at the net; a missed ball where it
crosses behind the robot) and h its height halfway to the goal.

## Executable strokes (``EnvConfig.executable``, off by default)
The robot executes only what its stroke planner accepts. With ``executable=True`` every stroke is
planned as the closed loop's first plan (from the ready pose, ``plan_lead_s`` before the hit,
capped by the ball's flight time); a rejected action is replaced by the nearest one the planner
accepts (``ttdrake.kinematics.executable``), and a ball for which none is accepted is lost: the
arm does not strike and the ball flies on as a miss (``ttdrake.learning.problem``). Off, the
action is executed unchecked, as in the paper's simulation (and the existing benchmarks).

## Episode end
Always terminated after one step. ``info`` holds the reward parameters (``landing``, ``height``),
``goal_error`` (m), the flags ``hit``, ``returned``, ``net``, the ``true_state``, the commanded
action in physical units (``executed_action``: the planner's accepted action with
``executable``; the robot profile's execution errors act on the racket on top of it) and
``accepted`` (False for a lost ball; always True without ``executable``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from ttdrake.learning.problem import DEFAULT_PLAN_LEAD_S, Episodes, OneStepProblem
from ttdrake.physics.config import PhysicsConfig
from ttdrake.scenarios import SCENARIO_NAMES, BallsConfig, make_scenario


@dataclass
class EnvConfig:
    """What the environment simulates (a scenario's ``world`` section)."""

    scenario: str = "serve"  # a name from ttdrake.scenarios.SCENARIO_NAMES
    # the incoming balls' distribution: the section of the scenario's kind (None there: the
    # name's default distribution)
    balls: BallsConfig = field(default_factory=BallsConfig)
    bounce: str = "paper"  # bounce model: "paper" or "realistic"
    noise: str = "none"  # noise profile: "none" or "robot"
    step: float = 1e-3  # s, RK4 step of the physics
    # Plan each stroke and execute what the planner accepts; a ball with no feasible action is
    # lost (see the module docstring). Off: the paper's unchecked strokes.
    executable: bool = False
    # s, time before the hit at which the closed loop's first plan starts from the ready pose
    # (capped by the ball's flight time): a parameter to set from the closed loop's measurement
    # of when its first usable hit prediction arrives. Used only with ``executable``.
    plan_lead_s: float = DEFAULT_PLAN_LEAD_S
    # How the world differs from the library's model: "none" (it is the model) or "mismatched"
    # (ttdrake.learning.worlds: racket, mount, camera, drag, Magnus and table off the model)
    mismatch: str = "none"

    def __post_init__(self) -> None:
        from ttdrake.learning.worlds import world_mismatch
        from ttdrake.physics.bounce import bounce_model
        from ttdrake.scenarios.noise import NOISE_PROFILES

        if self.scenario not in SCENARIO_NAMES:
            raise ValueError(
                f"unknown scenario {self.scenario!r}; known: {', '.join(SCENARIO_NAMES)}"
            )
        why = self.balls.mismatch(self.scenario)
        if why is not None:
            raise ValueError(f"balls.{why}")
        bounce_model(self.bounce)  # a bad name raises here, with the known names
        world_mismatch(self.mismatch)
        if self.noise not in NOISE_PROFILES:
            raise ValueError(
                f"unknown noise profile {self.noise!r}; known: {sorted(NOISE_PROFILES)}"
            )
        if not (self.step > 0.0 and self.plan_lead_s > 0.0):
            raise ValueError(
                f"step and plan_lead_s must be > 0 s, got {self.step}, {self.plan_lead_s}"
            )


def make_problem(config: EnvConfig) -> OneStepProblem:
    """The OneStepProblem an EnvConfig describes (names checked by their registries)."""
    from ttdrake.learning.worlds import world_mismatch
    from ttdrake.scenarios.noise import noise_profile

    world = world_mismatch(config.mismatch)
    if world is None:
        physics = PhysicsConfig.named(config.bounce, step=config.step)
    else:
        physics = world.physics(config.bounce, step=config.step)
    noise = noise_profile(config.noise)
    return OneStepProblem(
        scenario=make_scenario(
            config.scenario,
            physics=config.bounce if world is None else physics,
            config=config.balls.resolved(config.scenario),
        ),
        physics=physics,
        noise=None if noise.is_zero else noise,
        executable=config.executable,
        plan_lead_s=config.plan_lead_s,
        world=world,
    )


class TableTennisEnv(gym.Env):
    """See the module docstring."""

    metadata = {"render_modes": []}

    def __init__(self, config: EnvConfig | None = None, **overrides: Any) -> None:
        super().__init__()
        if config is None:
            config = EnvConfig(**overrides)
        elif overrides:
            raise ValueError("pass either an EnvConfig or keyword overrides, not both")
        self.config = config
        self.problem = make_problem(config)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.observation_space = gym.spaces.Box(-10.0, 10.0, (11,), np.float32)
        self._episode: Episodes | None = None
        self._index = 0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self._index = 0
        self._episode = self.problem.sample(self.np_random, 1, start_index=self._index)
        self._index += 1
        obs = np.clip(self._episode.observation()[0], -10.0, 10.0).astype(np.float32)
        return obs, {"episode_index": int(self._episode.index[0])}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._episode is None:
            raise RuntimeError("call reset() before step()")
        ep = self._episode
        res = self.problem.execute(ep, np.asarray(action, dtype=float)[None], self.np_random)
        info = {
            "landing": res.landing[0].copy(),
            "height": float(res.height[0]),
            "goal": ep.goal[0].copy(),
            "goal_error": float(res.goal_error[0]),
            "hit": bool(res.hit[0]),
            "returned": bool(res.returned[0]),
            "net": bool(res.net[0]),
            "true_state": ep.true_state[0].copy(),
            "executed_action": res.executed_action[0].copy(),
            "accepted": bool(res.accepted[0]),
        }
        obs = np.clip(ep.observation()[0], -10.0, 10.0).astype(np.float32)
        self._episode = None
        return obs, float(res.reward[0]), True, False, info


ENV_ID = "ttdrake/TableTennis-v0"


def register() -> None:
    """Register ENV_ID with gymnasium (idempotent)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="ttdrake.learning.env:TableTennisEnv")
