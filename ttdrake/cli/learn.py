"""``ttdrake learn``: an APRG learning run from scratch, with a plot and a Meshcat recording.

Learns for ``--episodes`` balls (default 200, the paper's budget) on a scenario, printing
progress. Every ball is appended to ``--out``/``episodes.jsonl`` as it is played (flushed and
fsync-ed) and the run checkpointed after it (``checkpoint.pt``: agent weights, optimiser states,
replay buffer, generator states; written atomically), so a killed run loses no ball: the same
command with ``--resume`` continues with the next one and ends as the uninterrupted run would
have, bit for bit (``ttdrake.learning.run_log``). At the end it writes into ``--out``:
``agent.pt`` (the file to copy to the robot), ``history.json``, ``learning_curve.png``,
``strokes.html`` (Meshcat: the last strokes with the arm's planned motion; open it in a browser
and press play) and ``config.yaml``, the run's resolved scenario (``ttdrake.config.scenario``;
``--config config.yaml`` repeats the run's settings).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from ttdrake.learning.aprg import AprgAgent, AprgConfig


def learn_scenario(args: argparse.Namespace):
    """The run's typed scenario (``ttdrake.config.scenario.Scenario``): the command's options,
    then ``--config`` (a YAML file of AprgConfig fields, read as ``learning.agent``, or a whole
    scenario file), then the ``--set`` overrides (a bare key is an AprgConfig field,
    ``critic_steps=150`` is ``learning.agent.critic_steps``; a dotted path reaches any field,
    ``world.noise=robot``). ``args`` is updated from it (scenario, bounce, noise, episodes,
    seed), so that the command reads one configuration. Errors are ConfigErrors naming the
    source and the field."""
    from ttdrake.config.loader import ConfigError, load_typed, read_yaml
    from ttdrake.config.scenario import LearningConfig, Scenario, load_scenario
    from ttdrake.learning.env import EnvConfig
    from ttdrake.learning.loop import learn_agent_config

    agent = learn_agent_config(args.paper_critic, args.seed)  # the model-prior or paper critic
    path = args.config
    data = read_yaml(path) if path is not None else None
    known = {f.name for f in dataclasses.fields(Scenario)}
    if isinstance(data, dict) and not known.intersection(data):
        agent = load_typed(AprgConfig, data, defaults=agent, where=path)
        path = None  # an AprgConfig file: read; a scenario file: load_scenario reads it
    try:
        defaults = Scenario(
            world=EnvConfig(scenario=args.scenario, bounce=args.bounce, noise=args.noise),
            learning=LearningConfig(agent=agent, episodes=args.episodes, seed=agent.seed),
        )
    except ValueError as exc:
        raise ConfigError("options", "", str(exc)) from exc
    scenario = load_scenario(path, args.set or [], defaults=defaults, bare_prefix="learning.agent")
    world, learning = scenario.world, scenario.learning
    args.scenario, args.bounce, args.noise = world.scenario, world.bounce, world.noise
    args.episodes, args.seed = learning.episodes, learning.seed
    return scenario


def collapse_warning(hist, warmup: int, recover: bool = False) -> str:
    """A warning for the progress line when, after the warm-up, fewer than half of the last
    COLLAPSE_WINDOW balls were returned (``ttdrake.learning.loop.collapsed``; the episode log's
    ``collapsed`` field), else ""; with ``recover`` (the agent's ``AprgConfig.recover``), it
    says that the next ball explores around the returned actions (``ttdrake.learning.recovery``)."""
    from ttdrake.learning.recovery import COLLAPSE_WINDOW, RECOVERING, collapsed

    if not collapsed(hist.returned, warmup):
        return ""
    rate = hist.last(COLLAPSE_WINDOW)["return_rate"]
    then = f"; {RECOVERING}" if recover else ""
    return f"  <- only {100 * rate:.0f}% returned: stuck or still learning{then}"


def plot_history(hist, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    err = 1000.0 * np.asarray(hist.goal_error)
    k = np.arange(1, len(err) + 1)
    window = max(1, min(10, len(err)))  # a run shorter than 10 balls: its own length
    run = np.convolve(err, np.ones(window) / window, mode="valid")
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(k, err, ".", alpha=0.4, label="goal error per ball")
    ax.plot(k[window - 1 :], run, "-", label=f"running mean ({window} balls)")
    ax.axhline(40.6, color="gray", ls="--", lw=1, label="paper APRG, simulation (40.6 mm)")
    ax.set_yscale("log")
    ax.set_xlabel("ball")
    ax.set_ylabel("distance to goal (mm)")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    import torch

    from ttdrake.config.scenario import dump_scenario
    from ttdrake.learning.env import make_problem
    from ttdrake.learning.loop import BALL_SEED_OFFSET, run_learning
    from ttdrake.learning.run_log import RunLog, RunLogError, write_text_atomic

    torch.set_num_threads(1)
    # A torch op without a deterministic implementation raises instead of varying between runs
    # (the agent also runs its arithmetic on one thread: ttdrake.learning.determinism).
    torch.use_deterministic_algorithms(True)
    scenario = learn_scenario(args)  # the one typed configuration; args follow it
    config, env_config = scenario.learning.agent, scenario.world
    problem = make_problem(env_config)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # What a resumed run must share with the run it continues (checked before anything is
    # written): the world, the agent's config and the balls' seed.
    seed = args.seed + BALL_SEED_OFFSET
    world, agent_config = dataclasses.asdict(env_config), dataclasses.asdict(config)
    identity = {"command": "learn", "world": world, "agent": agent_config, "seed": seed}
    try:
        done = RunLog(out).check_resume(identity) if args.resume else 0
    except RunLogError as exc:  # a folder of another run, or a damaged one: one line, no trace
        raise SystemExit(f"ttdrake learn: {exc}") from None
    dump_scenario(scenario, out / "config.yaml")  # the resolved configuration of this run
    agent = AprgAgent(config)
    critic = "model-prior critic" if config.critic_prior else "paper critic"
    if config.critic_model:
        critic = f"full-model prior ({config.critic_model} bounces) + residual critic"
    mismatch = scenario.world.mismatch
    world_text = f"{args.bounce} bounces, noise {args.noise}"
    if mismatch != "none":
        world_text += f", world {mismatch} (ttdrake.learning.worlds)"
    print(
        f"APRG ({critic}) on '{args.scenario}' ({world_text}), "
        f"{args.episodes} balls, {config.warmup} warm-up; writing to {out}/",
        flush=True,
    )
    if args.resume:
        print(f"  resuming after ball {done} (checkpoint in {out}/)", flush=True)

    def progress(i: int, hist) -> None:
        if (i + 1) % 10 == 0 or i + 1 == args.episodes:
            last = hist.last(10)
            print(
                f"  ball {i + 1:4d}: mean goal error (last 10) "
                f"{1000 * last['mean_goal_error']:7.1f} mm, "
                f"returned {100 * last['return_rate']:3.0f}%"
                f"  [{hist.seconds:5.1f} s]{collapse_warning(hist, config.warmup, config.recover)}",
                flush=True,
            )

    hist = run_learning(
        problem,
        agent,
        args.episodes,
        seed=seed,
        progress=progress,
        run_dir=out,
        resume=args.resume,
        identity=identity,
    )
    agent.save(out / "agent.pt")
    write_text_atomic(out / "history.json", json.dumps(hist.to_json()))
    final = hist.last(min(50, args.episodes))
    print(
        f"last {min(50, args.episodes)} balls: mean goal error "
        f"{1000 * final['mean_goal_error']:.1f} mm, return rate {100 * final['return_rate']:.0f}% "
        f"(paper's APRG in simulation: 40.6 mm)"
    )
    plot_history(hist, out / "learning_curve.png", f"APRG, {args.scenario}")
    if args.record > 0:
        from ttdrake.systems.stroke_recording import StrokeRecord, record_strokes

        rng = np.random.default_rng(args.seed + 2)
        eps = problem.scenario.sample(rng, args.record, start_index=args.episodes)
        records = []
        for j in range(args.record):
            action = agent.act(eps.hit_state[j], eps.goal[j], explore=False)
            records.append(
                StrokeRecord(
                    eps.launch[j],
                    float(eps.hit_time[j]),
                    eps.hit_state[j],
                    action,
                    f"stroke {j + 1}",
                )
            )
        log = record_strokes(records, out / "strokes.html", problem.physics)
        for line in log:
            print("  " + line)
        print(f"Meshcat recording: {out / 'strokes.html'}")
    print(f"agent: {out / 'agent.pt'}, curve: {out / 'learning_curve.png'}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("learn", help="APRG learning run with a plot and a Meshcat recording")
    p.add_argument("--scenario", default="serve", help="scenario name (ttdrake.scenarios)")
    p.add_argument("--bounce", default="paper", choices=["paper", "realistic"])
    p.add_argument("--noise", default="none", help="noise profile: none or robot")
    p.add_argument("--episodes", type=int, default=200, help="balls to learn from")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--config", help="YAML file of AprgConfig fields, or a scenario file")
    p.add_argument(
        "--set",
        action="append",
        metavar="PATH=VALUE",
        help="override: an AprgConfig field (critic_steps=150) or any scenario field "
        "(world.noise=robot); the value is YAML",
    )
    p.add_argument(
        "--paper-critic", action="store_true", help="the paper's critic (no model-prior features)"
    )
    p.add_argument("--record", type=int, default=3, help="strokes to record in Meshcat (0: none)")
    p.add_argument("--out", default="runs/learn", help="output folder")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out after its last checkpointed ball (same options)",
    )
    p.set_defaults(func=run)
