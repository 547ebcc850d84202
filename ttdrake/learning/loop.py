"""The learning loop: one ball at a time, as on the robot (act, execute, observe, train)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ttdrake.learning.aprg import AprgAgent
from ttdrake.learning.problem import OneStepProblem, action_to_normalised


@dataclass
class History:
    """Per-episode record of a learning run (metres, SI reward)."""

    goal_error: list[float] = field(default_factory=list)
    reward: list[float] = field(default_factory=list)
    returned: list[bool] = field(default_factory=list)
    hit: list[bool] = field(default_factory=list)
    landing: list[list[float]] = field(default_factory=list)
    goal: list[list[float]] = field(default_factory=list)
    action: list[list[float]] = field(default_factory=list)
    predicted: list[list[float]] = field(default_factory=list)
    seconds: float = 0.0

    def last(self, k: int) -> dict[str, float]:
        """Mean goal error (m) and return rate over the last k episodes."""
        e = np.asarray(self.goal_error[-k:])
        return {
            "mean_goal_error": float(e.mean()) if e.size else float("nan"),
            "return_rate": float(np.mean(self.returned[-k:])) if e.size else float("nan"),
        }

    def to_json(self) -> dict:
        return {k: v for k, v in self.__dict__.items()}


def run_learning(
    problem: OneStepProblem,
    agent: AprgAgent,
    episodes: int,
    seed: int,
    progress: Callable[[int, History], None] | None = None,
    checkpoint: Path | None = None,
    checkpoint_every: int = 25,
) -> History:
    """Learn for ``episodes`` balls; the environment's draws come from ``seed``.

    With ``checkpoint``, the agent (``.pt``) and the history (``.json``) are written every
    ``checkpoint_every`` episodes and at the end, so a killed run loses at most that much.
    """
    rng = np.random.default_rng(seed)
    hist = History()
    t0 = time.perf_counter()
    for i in range(episodes):
        ep = problem.sample(rng, 1, start_index=i)
        action = agent.act(ep.observed_state[0], ep.goal[0])
        predicted = agent.predict(ep.observed_state[0], action)[0]
        res = problem.execute(ep, action_to_normalised(action)[None], rng)
        # the action the arm executed (the nearest executable one where the planner refused the
        # request, with ``EnvConfig.executable``), which is the one the outcome belongs to
        agent.observe(
            ep.observed_state[0], ep.goal[0], res.executed_action[0], res.reward_params[0]
        )
        agent.train()
        hist.goal_error.append(float(res.goal_error[0]))
        hist.reward.append(float(res.reward[0]))
        hist.returned.append(bool(res.returned[0]))
        hist.hit.append(bool(res.hit[0]))
        hist.landing.append(res.landing[0].tolist())
        hist.goal.append(ep.goal[0].tolist())
        hist.action.append(action.tolist())
        hist.predicted.append(predicted.tolist())
        hist.seconds = time.perf_counter() - t0
        if progress is not None:
            progress(i, hist)
        if checkpoint is not None and ((i + 1) % checkpoint_every == 0 or i + 1 == episodes):
            save_checkpoint(checkpoint, agent, hist)
    return hist


def save_checkpoint(path: Path, agent: AprgAgent, hist: History) -> None:
    """Agent to ``path.pt`` and history to ``path.json``, each written atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".pt.tmp")
    agent.save(tmp)
    tmp.replace(path.with_suffix(".pt"))
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(hist.to_json()))
    tmp.replace(path.with_suffix(".json"))
