"""``ttdrake learn``: an APRG learning run from scratch, with a plot and a Meshcat recording.

Learns for ``--episodes`` balls (default 200, the paper's budget) on a scenario, printing
progress, checkpointing the agent and the history every 25 balls (a killed run keeps them), then
writes into ``--out``: ``agent.pt`` (the file to copy to the robot), ``history.json``,
``learning_curve.png`` and ``strokes.html`` (Meshcat: the last strokes with the arm's planned
motion; open it in a browser and press play).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
import yaml

from ttdrake.learning.aprg import AprgAgent, AprgConfig


def load_agent_config(
    path: str | None, overrides: list[str], seed: int, defaults: dict | None = None
) -> AprgConfig:
    """AprgConfig from ``defaults``, a YAML mapping and ``key=value`` overrides (later wins);
    unknown keys are errors."""
    values: dict = dict(defaults or {})
    if path is not None:
        data = yaml.safe_load(Path(path).read_text()) or {}
        if not isinstance(data, dict):
            raise ValueError(f"{path}: expected a mapping of AprgConfig fields")
        values.update(data)
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"--set expects key=value, got {item!r}")
        key, text = item.split("=", 1)
        values[key.strip()] = yaml.safe_load(text)
    fields = {f.name: f for f in dataclasses.fields(AprgConfig)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ValueError(f"unknown AprgConfig key(s) {unknown}; known: {sorted(fields)}")
    if "warmup_action" in values:
        values["warmup_action"] = tuple(float(v) for v in values["warmup_action"])
    values.setdefault("seed", seed)
    return AprgConfig(**values)


def plot_history(hist, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    err = 1000.0 * np.asarray(hist.goal_error)
    k = np.arange(1, len(err) + 1)
    run = np.convolve(err, np.ones(10) / 10, mode="valid")
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(k, err, ".", alpha=0.4, label="goal error per ball")
    ax.plot(k[9:], run, "-", label="running mean (10 balls)")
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

    from ttdrake.learning.env import EnvConfig, make_problem
    from ttdrake.learning.loop import run_learning, save_checkpoint
    from ttdrake.systems.stroke_recording import StrokeRecord, record_strokes

    torch.set_num_threads(1)
    # The model-prior critic is this command's default (our most accurate); --paper-critic gives
    # the paper's critic.
    defaults = {} if args.paper_critic else {"critic_prior": True}
    config = load_agent_config(args.config, args.set or [], args.seed, defaults)
    env_config = EnvConfig(scenario=args.scenario, bounce=args.bounce, noise=args.noise)
    problem = make_problem(env_config)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    agent = AprgAgent(config)
    critic = "model-prior critic" if config.critic_prior else "paper critic"
    print(
        f"APRG ({critic}) on '{args.scenario}' ({args.bounce} bounces, noise {args.noise}), "
        f"{args.episodes} balls, {config.warmup} warm-up; writing to {out}/",
        flush=True,
    )

    def progress(i: int, hist) -> None:
        if (i + 1) % 10 == 0 or i + 1 == args.episodes:
            last = hist.last(10)
            print(
                f"  ball {i + 1:4d}: mean goal error (last 10) "
                f"{1000 * last['mean_goal_error']:7.1f} mm, "
                f"returned {100 * last['return_rate']:3.0f}%"
                f"  [{hist.seconds:5.1f} s]",
                flush=True,
            )

    hist = run_learning(
        problem,
        agent,
        args.episodes,
        seed=args.seed + 1000,
        progress=progress,
        checkpoint=out / "agent",
    )
    save_checkpoint(out / "agent", agent, hist)
    (out / "history.json").write_text(json.dumps(hist.to_json()))
    final = hist.last(min(50, args.episodes))
    print(
        f"last {min(50, args.episodes)} balls: mean goal error "
        f"{1000 * final['mean_goal_error']:.1f} mm, return rate {100 * final['return_rate']:.0f}% "
        f"(paper's APRG in simulation: 40.6 mm)"
    )
    plot_history(hist, out / "learning_curve.png", f"APRG, {args.scenario}")
    if args.record > 0:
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
    p.add_argument("--config", help="YAML file of AprgConfig fields")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="AprgConfig override")
    p.add_argument(
        "--paper-critic", action="store_true", help="the paper's critic (no model-prior features)"
    )
    p.add_argument("--record", type=int, default=3, help="strokes to record in Meshcat (0: none)")
    p.add_argument("--out", default="runs/learn", help="output folder")
    p.set_defaults(func=run)
