"""The learning loop: one ball at a time, as on the robot (act, execute, observe, train).

A run is a function of its seeds alone: episode i draws its ball, its noise and its execution
from ``np.random.default_rng((seed, i))`` and the agent draws from generators seeded by (agent
seed, episode) (``ttdrake.learning.determinism``). With a run folder, every episode is appended
to its log as it happens and the run state checkpointed after it (``ttdrake.learning.run_log``),
so a killed run resumes with the next ball and ends with the same log and weights, bit for bit,
as a run that was never stopped.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ttdrake.learning.aprg import AprgAgent, AprgConfig
from ttdrake.learning.problem import OneStepProblem, action_to_normalised
from ttdrake.learning.recovery import (  # noqa: F401 (re-exported: the loop's collapse signal)
    COLLAPSE_RETURN_RATE,
    COLLAPSE_WINDOW,
    collapsed,
)
from ttdrake.learning.run_log import RunLog

# The per-episode fields of History, in the order of an episode record.
EPISODE_FIELDS = (
    "goal_error",
    "reward",
    "returned",
    "hit",
    "landing",
    "goal",
    "action",
    "predicted",
)


#: ``ttdrake learn`` draws its balls from (agent seed + this, episode): the balls and the
#: agent's own draws come from different seeds
BALL_SEED_OFFSET = 1000


def learn_agent_config(paper_critic: bool, seed: int) -> AprgConfig:
    """The agent of ``ttdrake learn`` (and of benchmarks/robustness.py): the model-prior critic
    (our most accurate), or with ``paper_critic`` the paper's critic (no model-prior features);
    the other fields AprgConfig's defaults."""
    return AprgConfig(critic_prior=not paper_critic, seed=seed)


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

    def __len__(self) -> int:
        return len(self.goal_error)

    def last(self, k: int) -> dict[str, float]:
        """Mean goal error (m) and return rate over the last k episodes."""
        e = np.asarray(self.goal_error[-k:])
        return {
            "mean_goal_error": float(e.mean()) if e.size else float("nan"),
            "return_rate": float(np.mean(self.returned[-k:])) if e.size else float("nan"),
        }

    def append(self, record: dict) -> None:
        """Add one episode from its record (``episode_record``; an episode-log line)."""
        for name in EPISODE_FIELDS:
            getattr(self, name).append(record[name])

    def to_json(self) -> dict:
        return {k: v for k, v in self.__dict__.items()}


def episode_record(index: int, ep, res, action: np.ndarray, predicted: np.ndarray) -> dict:
    """One episode's log record (JSON types; no wall-clock times, so that the log of a run is
    the same bytes every time it runs)."""
    return {
        "episode": index,
        "goal_error": float(res.goal_error[0]),
        "reward": float(res.reward[0]),
        "returned": bool(res.returned[0]),
        "hit": bool(res.hit[0]),
        "landing": res.landing[0].tolist(),
        "goal": ep.goal[0].tolist(),
        "action": np.asarray(action, dtype=float).tolist(),
        "predicted": np.asarray(predicted, dtype=float).tolist(),
    }


def play_episode(problem: OneStepProblem, agent: AprgAgent, seed: int, index: int) -> dict:
    """Episode ``index``: draw the ball from (seed, index), act, execute, observe, train."""
    rng = np.random.default_rng((seed, index))
    ep = problem.sample(rng, 1, start_index=index)
    action = agent.act(ep.observed_state[0], ep.goal[0])
    predicted = agent.predict(ep.observed_state[0], action, ep.goal[0])[0]
    res = problem.execute(ep, action_to_normalised(action)[None], rng)
    # the action the arm executed (the nearest executable one where the planner refused the
    # request, with ``EnvConfig.executable``), which is the one the outcome belongs to
    agent.observe(ep.observed_state[0], ep.goal[0], res.executed_action[0], res.reward_params[0])
    agent.train()
    return episode_record(index, ep, res, action, predicted)


def run_learning(
    problem: OneStepProblem,
    agent: AprgAgent,
    episodes: int,
    seed: int,
    progress: Callable[[int, History], None] | None = None,
    run_dir: str | Path | None = None,
    resume: bool = False,
    checkpoint_every: int = 1,
    identity: dict | None = None,
) -> History:
    """Learn until ``episodes`` balls; episode i's draws come from (``seed``, i).

    With ``run_dir``, each episode's record goes to its episode log (flushed, fsync-ed) and the
    loop's state (the agent's ``state_dict``, the time spent) to its checkpoint every
    ``checkpoint_every`` episodes and after the last. With ``resume``, the agent is restored
    from the checkpoint there and the run goes on with the next ball; log lines past the
    checkpoint are dropped and their episodes played again (the same lines, the run being
    deterministic). ``identity`` (scenario, ...: what the caller's problem was built from) is
    stored with the checkpoint and checked on resume, as are ``seed`` and the agent's config.
    ``progress(i, history)`` is called after each episode played.
    """
    if checkpoint_every < 1:
        raise ValueError(f"checkpoint_every must be >= 1, got {checkpoint_every}")
    hist = History()
    log = None
    start = 0
    spent = 0.0
    if run_dir is not None:
        log = RunLog(run_dir)
        point = log.start(resume, {**(identity or {}), "seed": seed})
        if point.state is not None:
            agent.load_state_dict(point.state["agent"])
            spent = float(point.state["seconds"])
        for record in point.records:
            hist.append(record)
        start = point.next_episode
    t0 = time.perf_counter()
    try:
        for i in range(start, episodes):
            record = play_episode(problem, agent, seed, i)
            hist.append(record)
            # the collapse warning of the progress line, in the log too
            record["collapsed"] = collapsed(hist.returned, agent.config.warmup)
            hist.seconds = spent + time.perf_counter() - t0
            if log is not None:
                log.append(record)
                if (i + 1) % checkpoint_every == 0 or i + 1 == episodes:
                    state = {"agent": agent.state_dict(), "seconds": hist.seconds}
                    log.checkpoint(state, next_episode=i + 1)
            if progress is not None:
                progress(i, hist)
    finally:
        if log is not None:
            log.close()
    hist.seconds = spent + time.perf_counter() - t0
    return hist
