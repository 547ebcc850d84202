"""A simulation run: the closed loop learning online, ball by ball, with its files.

:func:`run_simulation` is what ``ttdrake simulate`` runs (and a notebook can call): it builds the
closed loop on the simulated plant (``build_simulated_loop``), plays ``episodes`` balls of a
scenario with APRG learning between them (``run_episode``, the episode loop of
``run_episodes``), and writes into its output folder:

- ``episodes.jsonl``: one :class:`EpisodeResult` per line (``to_json``), appended as each ball
  is played, flushed and fsynced, so a killed run keeps every ball it played;
- ``checkpoint.pt``: the run's state after the last ball (the diagram's snapshot, the agent),
  written atomically after its log line: ``resume`` goes on from there;
- ``agent.pt``: the agent (weights, config, replay buffer; ``AprgAgent.load``);
- ``learning_curve.png``: the true distance of each return to its goal (mm, log scale) and its
  running mean, misses and balls hit but not returned marked, the warm-up shaded;
- ``summary.json``: the figures of :func:`summarise` (last-50 goal error, return rate, accepted
  fraction, misses, collisions, time per ball) and the run's setup;
- the Meshcat recording of the chosen balls, where asked (``systems/loop_meshcat.py``);
- ``traces/episode_0007.npz`` (ball 7, 1-based): each ball's measured joints, plan, estimates
  and true ball (``systems/replay.py``, what ``ttdrake replay`` draws), written atomically
  before the ball's log line (``traces=False``: none).

Everything is passed in as config objects (``SimPlantConfig``: the world, its cameras and
their seed; ``ControllerConfig``; the agent or its ``AprgConfig``; the scenario's name; the
balls' seed), so a typed scenario file only has to build them.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydrake.geometry import Meshcat

from ttdrake.config.loader import to_plain
from ttdrake.kinematics.robot import build_robot_model
from ttdrake.learning.aprg import AprgAgent, AprgConfig
from ttdrake.learning.loop import collapsed
from ttdrake.learning.recovery import RECOVERING
from ttdrake.learning.run_log import CHECKPOINT_FILE, RunLog, write_text_atomic
from ttdrake.learning.tuned import aprg_config, tuned_config
from ttdrake.scenarios import make_scenario
from ttdrake.systems.closed_loop import ScenarioBalls, build_simulated_loop
from ttdrake.systems.controller import ControllerConfig
from ttdrake.systems.episodes import EpisodeResult, run_episode
from ttdrake.systems.loop_meshcat import LoopMeshcat
from ttdrake.systems.replay import TRACES_DIR, episode_trace, trace_path, write_trace
from ttdrake.systems.sim_plant import SimPlantConfig

EPISODES_FILE = "episodes.jsonl"
AGENT_FILE = "agent.pt"
CURVE_FILE = "learning_curve.png"
SUMMARY_FILE = "summary.json"
WINDOW = 50  #: balls of the "last 50" figures (the paper's)
RUNNING_MEAN = 10  #: balls of the curve's running mean and of the progress line
PAPER_APRG_MM = 40.6  #: the paper's APRG in simulation (one-step), mm: the curve's reference

Progress = Callable[[EpisodeResult, list[EpisodeResult]], None]


def default_agent_config(seed: int) -> AprgConfig:
    """The closed-loop benchmark's agent: APRG with the tuned values of
    ``ttdrake/learning/tuned/aprg.json`` and the model-prior critic, seeded."""
    return dataclasses.replace(aprg_config("aprg", tuned_config("aprg"), seed), critic_prior=True)


@dataclass
class SimulationRun:
    """What :func:`run_simulation` played and wrote."""

    results: list[EpisodeResult]
    summary: dict
    agent: AprgAgent
    files: dict[str, Path] = field(default_factory=dict)


def summarise(results: Sequence[EpisodeResult], window: int = WINDOW) -> dict:
    """The run's figures (errors in mm, fractions in [0, 1]); the last-``window`` ones over the
    last ``min(window, len(results))`` balls. Goal errors are the true ones, misses counted
    with their crossing point, as in the closed-loop benchmark."""
    if not results:
        raise ValueError("summarise: no episodes")
    last = list(results)[-window:]
    error_mm = np.array([1e3 * r.goal_error for r in results])

    def frac(rs, key) -> float:
        return float(np.mean([bool(getattr(r, key)) for r in rs]))

    return {
        "episodes": len(results),
        "last50_balls": len(last),
        "last50_error_mm": float(np.mean(error_mm[-len(last) :])),
        "last50_return_rate": frac(last, "returned"),
        "last50_accepted_fraction": frac(last, "accepted"),
        "mean_error_mm": float(np.mean(error_mm)),
        "median_error_mm": float(np.median(error_mm)),
        "return_rate": frac(results, "returned"),
        "accepted_fraction": frac(results, "accepted"),
        "fallback_fraction": frac(results, "fallback"),
        "miss_fraction": float(np.mean([not r.hit for r in results])),
        "learned_fraction": frac(results, "learned"),
        "executed_collisions": int(sum(r.executed_collisions for r in results)),
        "sim_s_per_episode": float(np.mean([r.sim_s for r in results])),
        "wall_s_per_episode": float(np.mean([r.wall_s for r in results])),
        "train_s_per_episode": float(np.mean([r.train_s for r in results])),
        "goal_error_mm": error_mm.tolist(),
    }


def progress_line(
    results: Sequence[EpisodeResult],
    episodes: int,
    elapsed_s: float,
    warmup: int | None = None,
    recover: bool = False,
) -> str:
    """One line about the ball just played and the last RUNNING_MEAN balls; with the agent's
    ``warmup``, the collapse warning of ``ttdrake learn`` (``ttdrake.learning.loop.collapsed``)
    where, after the warm-up, fewer than half of the last 10 balls were returned, saying that
    the agent recovers (``ttdrake.learning.recovery``) with its ``recover``."""

    r, last = results[-1], list(results)[-RUNNING_MEAN:]
    done = len(results)
    bar = "#" * round(20 * done / episodes)
    error = np.mean([x.goal_error for x in last])
    state = "returned" if r.returned else ("missed" if not r.hit else "not returned")
    return (
        f"ball {done:4d}/{episodes} [{bar:<20}] {1e3 * r.goal_error:6.0f} mm {state:<12} | "
        f"last {len(last)}: {1e3 * error:6.1f} mm, returned "
        f"{100 * np.mean([x.returned for x in last]):3.0f}%, accepted "
        f"{100 * np.mean([x.accepted for x in last]):3.0f}% | {elapsed_s:6.1f} s"
    ) + _collapse_note(results, warmup, recover)


def _collapse_note(results: Sequence[EpisodeResult], warmup: int | None, recover: bool) -> str:
    """``progress_line``'s collapse warning ("" without a warm-up or a collapse)."""
    if warmup is None or not collapsed([x.returned for x in results], warmup):
        return ""
    return "  <- few returned: stuck or still learning" + (f"; {RECOVERING}" if recover else "")


def plot_learning_curve(
    results: Sequence[EpisodeResult], path: str | Path, title: str, warmup: int = 0
) -> None:
    """The paper's learning-curve figure: distance to the goal per ball and its running mean."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    err = np.array([1e3 * r.goal_error for r in results])
    k = np.arange(1, len(err) + 1)
    returned = np.array([r.returned for r in results])
    hit = np.array([r.hit for r in results])
    fig, ax = plt.subplots(figsize=(7, 4))
    if warmup > 0:
        ax.axvspan(0.5, min(warmup, len(err)) + 0.5, color="0.92", label="warm-up")
    ax.plot(k[returned], err[returned], ".", alpha=0.5, label="returned: distance to goal")
    short = hit & ~returned
    ax.plot(k[short], err[short], "v", color="tab:orange", ms=4, label="hit, not returned")
    ax.plot(k[~hit], err[~hit], "x", color="tab:red", ms=5, label="missed")
    n = min(RUNNING_MEAN, len(err))
    ok = np.isfinite(err)
    if ok.sum() >= n:
        run = np.convolve(err[ok], np.ones(n) / n, mode="valid")
        ax.plot(k[ok][n - 1 :], run, "-", color="tab:blue", label=f"running mean ({n} balls)")
    ax.axhline(PAPER_APRG_MM, color="gray", ls="--", lw=1, label="paper APRG, simulation")
    ax.set_yscale("log")
    ax.set_xlabel("ball")
    ax.set_ylabel("distance to goal (mm)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_simulation(
    out_dir: str | Path,
    episodes: int,
    plant_config: SimPlantConfig | None = None,
    controller_config: ControllerConfig | None = None,
    agent: AprgAgent | AprgConfig | None = None,
    scenario: str = "serve",
    balls: Any = None,
    seed: int = 0,
    gap_s: float = 0.5,
    record_episodes: Sequence[int] = (),
    record_path: str | Path | None = None,
    meshcat: Meshcat | None = None,
    live: bool = False,
    progress: Progress | None = None,
    traces: bool = True,
    resume: bool = False,
    identity: dict | None = None,
) -> SimulationRun:
    """Play ``episodes`` balls through the closed loop, learning online; write the files of
    the module docstring into ``out_dir``.

    ``plant_config``: the simulated world (its ``world`` is also the scenario's physics; None:
    ``SimPlantConfig(world="paper", seed=seed)``). ``controller_config``: None, the controller
    models the world it is in (``build_simulated_loop``). ``agent``: an agent to go on
    learning, a config for a new one, or None for :func:`default_agent_config` (``seed``).
    ``scenario``: the balls' scenario name, ``balls`` its distribution (a config of the name's
    kind, ``ttdrake.scenarios.default_config``; None: the name's default). ``seed``: the balls
    (episode i's from ``default_rng((seed, i))``). ``gap_s``: simulated
    time between a landing and the next launch. ``record_episodes`` (0-based) are recorded
    into ``record_path`` (HTML); ``meshcat`` is the server to draw in (None: one is started
    where needed); ``live`` draws every ball there as it is played. ``progress`` is called
    after each ball with its result and all results so far. ``traces``: write each ball's
    trace for ``ttdrake replay``.

    Kill-safe: each ball's log line is fsynced as it is played and then the run's state (the
    diagram's :meth:`~ttdrake.systems.closed_loop.ClosedLoop.snapshot`, the agent's
    ``state_dict``) is checkpointed atomically (``ttdrake.learning.run_log.RunLog``). With
    ``resume``, a run killed in ``out_dir`` goes on with the ball after its checkpoint and plays
    what the uninterrupted run would have (the same log lines but for ``TIMING_FIELDS``, the same
    agent). ``identity`` (a JSON-like dict: whatever the run was built from) is stored with the
    checkpoint and must match on resume (None: the arguments here that are plain values).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    record = sorted(set(int(i) for i in record_episodes))
    if record and record_path is None:
        raise ValueError("record_episodes given without a record_path")
    if record_path is not None and not record:
        raise ValueError("record_path given without record_episodes")
    bad = [i for i in record if not 0 <= i < episodes]
    if bad:
        raise ValueError(f"record_episodes {bad} outside the run's episodes 0..{episodes - 1}")
    plant_config = plant_config or SimPlantConfig(world="paper", seed=seed)
    if agent is None:
        agent = default_agent_config(seed)
    if isinstance(agent, AprgConfig):
        agent = AprgAgent(agent)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    if identity is None:  # plain JSON values (numpy arrays in a config become lists)
        identity = to_plain(
            {
                "command": "simulate",
                "scenario": scenario,
                "balls": None if balls is None else asdict(balls),
                "world": plant_config.world,
                "cameras": plant_config.cameras,
                "plant_seed": plant_config.seed,
                "seed": seed,
                "gap_s": gap_s,
                "agent": asdict(agent.config),
                "controller": None if controller_config is None else asdict(controller_config),
            }
        )

    robot = build_robot_model()  # the racket tracking error and the collision query
    loop = build_simulated_loop(agent, plant_config, controller_config)
    source = ScenarioBalls(make_scenario(scenario, physics=plant_config.world, config=balls), seed)
    view = None
    if record or live:
        view = LoopMeshcat(loop, meshcat if meshcat is not None else Meshcat(), live=live)

    files = {"episodes": out / EPISODES_FILE, "checkpoint": out / CHECKPOINT_FILE}
    if traces:
        files["traces"] = out / TRACES_DIR
    log = RunLog(out, log_name=EPISODES_FILE, checkpoint_name=CHECKPOINT_FILE)
    point = log.start(resume, identity)
    if point.next_episode > episodes:
        log.close()
        raise ValueError(
            f"{out} holds a run of {point.next_episode} balls already, more than the {episodes} "
            "asked for"
        )
    results = [EpisodeResult.from_json(r) for r in point.records]
    spent = 0.0
    if point.state is not None:
        agent.load_state_dict(point.state["agent"])
        loop.restore(point.state["loop"])
        policy = loop.controller.policy
        policy.set_agent(policy.GetMyMutableContextFromRoot(loop.context), agent)
        spent = float(point.state["seconds"])
    missed = [i + 1 for i in record if i < point.next_episode]
    if missed:
        print(
            f"note: balls {missed} were played before the resume and are not in the recording "
            f"(ttdrake replay {out} --episode K draws one from its trace)",
            flush=True,
        )
    with log:
        for i in range(point.next_episode, episodes):
            draw = source.draw(i)
            if view is not None:
                view.begin(i, draw.goal, record=i in record)
            result = run_episode(loop, agent, draw, learn=True, model=robot)
            if view is not None:
                view.end(result)
            if traces:  # before the log line: every logged ball has its trace
                write_trace(trace_path(out, i), episode_trace(loop, result))
            log.append(result.to_json())
            results.append(result)
            if progress is not None:
                progress(result, results)
            loop.simulator.AdvanceTo(loop.time + gap_s)
            loop.clear_logs()  # what run_episode does first: the snapshot need not carry them
            state = {
                "loop": loop.snapshot(),
                "agent": agent.state_dict(),
                "seconds": spent + time.perf_counter() - t_start,
            }
            log.checkpoint(state, next_episode=i + 1)

    files["agent"] = out / AGENT_FILE
    agent.save(files["agent"])  # atomic
    title = f"ttdrake simulate: APRG on '{scenario}', {plant_config.world} world, closed loop"
    files["curve"] = out / CURVE_FILE
    plot_learning_curve(results, files["curve"], title, agent.config.warmup)
    if view is not None and record:
        files["recording"] = view.write_html(record_path, title)
    summary = summarise(results)
    summary["setup"] = {
        "scenario": scenario,
        "world": plant_config.world,
        "cameras": plant_config.cameras,
        "controller_model": loop.controller.config.model,
        "seed": seed,
        "gap_s": gap_s,
        "agent": "APRG, model-prior critic" if agent.config.critic_prior else "APRG",
        "warmup": agent.config.warmup,
        "recorded_episodes": [i + 1 for i in record],
        "wall_time_s": spent + time.perf_counter() - t_start,
        "resumed_after_ball": point.next_episode if resume else None,
        "files": {k: str(v) for k, v in files.items()},
    }
    files["summary"] = out / SUMMARY_FILE
    write_text_atomic(files["summary"], json.dumps(summary, indent=2) + "\n")
    return SimulationRun(results=results, summary=summary, agent=agent, files=files)


__all__ = [
    "SimulationRun",
    "default_agent_config",
    "plot_learning_curve",
    "progress_line",
    "run_simulation",
    "summarise",
]
