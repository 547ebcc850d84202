"""``ttdrake simulate``: the closed loop learning online, with a plot, the episode log, the agent
and a Meshcat recording of chosen balls.

The whole diagram runs (cameras -> perception -> APRG -> planner -> the simulated arm on its RSI
controller model -> the racket the arm moves -> the ball), ball after ball, APRG learning
between them (``ttdrake.systems.simulate_run.run_simulation``). It prints one line per ball
and writes into ``--out``: ``episodes.jsonl`` (one line per ball, as it is played),
``agent.pt``, ``learning_curve.png``, ``summary.json`` and, unless ``--no-record``, the HTML
recording (``--record``, default ``strokes.html``) of the balls ``--record-episodes`` names.
Each ball is on disk as it is played (its log line fsynced, then the run's checkpoint
``checkpoint.pt`` written atomically): ``--resume`` goes on with a killed run from the next ball
and ends as the uninterrupted run would (balls recorded before the kill are not in the
recording; ``ttdrake replay`` draws them from their traces).

Without options it is the README's main command (``make demo``): the serve scenario in the
paper's world (elastic bounces), 120 balls, seed 0 (the realistic world, ``--world realistic``,
learns poorly in the closed loop: see the README). Every setting is a field of the typed scenario
(``ttdrake.config.scenario``): a scenario file, the options above as shorthands, ``--set
path.to.field=value`` for any field; the resolved scenario is written to ``config.yaml``.

``--plant hardware`` runs the same controller on the KR6 over RSI and the cameras of
``plant.hardware``, after a safety preamble (``ttdrake.systems.hardware_run``: the speed
override ``robot.speed_scale``, full speed only with ``--full-speed``; the arm checked at the
ready pose before any command; Ctrl-C ramps the arm to rest and sends Stop).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

DEFAULT_EPISODES = 120  #: the demo's balls (under 5 minutes on a 2-core machine)
DEFAULT_SEED = 0  #: the demo's seed
DEFAULT_RECORD = (1, -2, -1)  #: the first ball (warm-up) and the last two
#: options that are shorthands for scenario fields
SHORTHANDS = {
    "scenario": ("world.scenario",),
    "world": ("world.bounce",),
    "cameras": ("plant.sim.cameras",),
    "episodes": ("learning.episodes",),
    "seed": ("learning.seed", "plant.sim.seed"),
    "plant": ("plant.kind",),
}


def record_indices(numbers: list[int], episodes: int) -> list[int]:
    """0-based episodes from 1-based ball numbers; negative numbers count from the end (-1:
    the last ball). Numbers outside the run are errors; repeats are dropped."""
    out = set()
    for k in numbers:
        i = k - 1 if k > 0 else episodes + k
        if k == 0 or not 0 <= i < episodes:
            raise ValueError(f"--record-episodes {k}: the run has balls 1..{episodes}")
        out.add(i)
    return sorted(out)


def shorthand_overrides(args: argparse.Namespace) -> list[str]:
    """The options that name a scenario field, as ``--set`` items (before the user's own)."""
    items = []
    for option, paths in SHORTHANDS.items():
        value = getattr(args, option)
        if value is not None:
            items += [f"{path}={value}" for path in paths]
    return items + list(args.set or [])


def load_run_scenario(args: argparse.Namespace):
    """The run's scenario: the embedded defaults (the shipped serve scenario in the paper's
    world, DEFAULT_EPISODES balls, DEFAULT_SEED, the closed-loop benchmark's agent), then the
    scenario file, then the options and ``--set`` items. Raises ConfigError."""
    from ttdrake.config.scenario import load_scenario, scenario_file
    from ttdrake.systems.simulate_run import default_agent_config

    defaults = load_scenario(
        scenario_file("serve"),
        [
            f"learning.episodes={DEFAULT_EPISODES}",
            f"learning.seed={DEFAULT_SEED}",
            f"plant.sim.seed={DEFAULT_SEED}",
        ],
    )
    defaults.learning.agent = default_agent_config(DEFAULT_SEED)
    return load_scenario(args.scenario_file, shorthand_overrides(args), defaults=defaults)


def run_identity(scenario, gap_s: float) -> dict:
    """What a resumed run must share with the run it continues: the resolved scenario but for
    its number of balls (a resume may go on to more), and the gap between balls."""
    import dataclasses

    identity = dataclasses.asdict(scenario)
    identity["learning"].pop("episodes", None)
    return {"command": "simulate", "scenario": identity, "gap_s": gap_s}


def run_on_robot(args: argparse.Namespace, scenario, run_args: dict) -> int:
    """``--plant hardware``: the same controller on the KR6 and the cameras, after the safety
    preamble of ``ttdrake.systems.hardware_run`` (speed override, the ready-pose check, Ctrl-C
    ramps to rest and sends Stop)."""
    import torch

    from ttdrake.config.scenario import dump_scenario
    from ttdrake.hardware.camera_driver import CaptureSource, StereoCameraDriver
    from ttdrake.hardware.rsi_driver import RsiDriver
    from ttdrake.learning.aprg import AprgAgent
    from ttdrake.systems.hardware_run import NoController, ReadyPoseError, run_hardware
    from ttdrake.systems.simulate_run import progress_line

    safety = run_args["safety"]
    if safety.speed_override == 1.0 and not args.full_speed:
        print(
            "ttdrake simulate: robot.speed_scale is 1.0 (full speed) on the robot; first runs "
            "use 0.1 (--set robot.speed_scale=0.1); pass --full-speed to play at full speed",
            file=sys.stderr,
        )
        return 2
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    dump_scenario(scenario, out / "config.yaml")
    rig = run_args["rig"]
    try:
        cameras = StereoCameraDriver(
            CaptureSource(run_args["camera_left"], fps=rig.left.rate_hz),
            CaptureSource(run_args["camera_right"], fps=rig.right.rate_hz),
            trigger=run_args["trigger"],
            rig=rig,
            # up to a frame apart: the estimator pairs across the skew (stereo.capture_times)
            max_skew_s=1.0 / rig.left.rate_hz,
        )
    except OSError as exc:
        print(f"ttdrake simulate: a camera did not open: {exc}", file=sys.stderr)
        return 2
    driver = RsiDriver(run_args["rsi_config"]).start()
    episodes = run_args["episodes"]
    t0 = time.perf_counter()

    def progress(result, results) -> None:
        if len(results) % args.every == 0 or len(results) == episodes:
            print(progress_line(results, episodes, time.perf_counter() - t0), flush=True)

    try:
        session = run_hardware(
            out,
            episodes,
            driver,
            cameras,
            run_args["hardware_plant_config"],
            rig,
            run_args["controller_config"],
            AprgAgent(run_args["agent"]),
            safety=safety,
            balls=run_args["balls"],
            say=lambda line: print(line, flush=True),
            progress=progress,
        )
    except (NoController, ReadyPoseError, FileExistsError) as exc:
        print(f"ttdrake simulate: {exc}", file=sys.stderr)
        return 2
    played = len(session.results)
    print(f"{played} balls played{' (stopped by Ctrl-C)' if session.interrupted else ''}; {out}/")
    return 0


def run(args: argparse.Namespace) -> int:
    from ttdrake.config.loader import ConfigError
    from ttdrake.config.run_args import scenario_to_run_args
    from ttdrake.config.scenario import dump_scenario

    try:
        scenario = load_run_scenario(args)
        run_args = scenario_to_run_args(scenario)
    except ConfigError as exc:
        print(f"ttdrake simulate: {exc}", file=sys.stderr)
        return 2
    if scenario.plant.kind == "hardware":
        return run_on_robot(args, scenario, run_args)
    episodes, seed = scenario.learning.episodes, scenario.learning.seed
    numbers = args.record_episodes
    if numbers is None:  # the default, shortened for a short run
        numbers = [k for k in DEFAULT_RECORD if abs(k) <= episodes]
    try:
        record = [] if args.no_record else record_indices(numbers, episodes)
    except ValueError as exc:
        print(f"ttdrake simulate: {exc}", file=sys.stderr)
        return 2

    import torch

    from ttdrake.learning.run_log import RunLog, RunLogError
    from ttdrake.systems.simulate_run import EPISODES_FILE, progress_line, run_simulation

    torch.set_num_threads(1)  # the diagram and the training share the cores
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    identity = run_identity(scenario, args.gap)
    try:  # checked before anything is written: a folder of another run stays as it is
        done = RunLog(out, log_name=EPISODES_FILE).check_resume(identity) if args.resume else 0
    except RunLogError as exc:
        print(f"ttdrake simulate: {exc}", file=sys.stderr)
        return 2
    if done > episodes:
        print(
            f"ttdrake simulate: {out} holds {done} balls already, more than --episodes {episodes}",
            file=sys.stderr,
        )
        return 2
    dump_scenario(scenario, out / "config.yaml")  # the resolved configuration of this run
    record_path = None if args.no_record else out / args.record
    meshcat = None
    if args.meshcat:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
        print(f"Meshcat (live, every ball): {meshcat.web_url()}", flush=True)
    plant = run_args["plant_config"]
    print(
        f"ttdrake simulate: APRG learning '{scenario.world.scenario}' in the closed loop, "
        f"{scenario.world.bounce} world, {plant.cameras} cameras, {episodes} balls, seed {seed}; "
        f"writing to {out}/ (resolved configuration: config.yaml)",
        flush=True,
    )
    if args.resume:
        print(f"resuming after ball {done} (checkpoint in {out}/)", flush=True)
    if record:
        balls = ", ".join(str(i + 1) for i in record)
        live = "" if args.meshcat else " (Meshcat serves the recording only; --meshcat: live)"
        print(f"recording balls {balls} into {record_path}{live}", flush=True)
    t0 = time.perf_counter()
    warmup, recover = scenario.learning.agent.warmup, scenario.learning.agent.recover

    def progress(result, results) -> None:
        if len(results) % args.every == 0 or len(results) == episodes:
            line = progress_line(results, episodes, time.perf_counter() - t0, warmup, recover)
            print(line, flush=True)

    sim = run_simulation(
        out,
        gap_s=args.gap,
        record_episodes=record,
        record_path=record_path,
        meshcat=meshcat,
        live=args.meshcat,
        progress=progress,
        resume=args.resume,
        identity=identity,
        **run_args,
    )
    s = sim.summary
    print(
        f"last {s['last50_balls']} balls: mean goal error {s['last50_error_mm']:.1f} mm, "
        f"returned {100 * s['last50_return_rate']:.0f}%, final stroke accepted "
        f"{100 * s['last50_accepted_fraction']:.0f}%; misses {100 * s['miss_fraction']:.1f}%, "
        f"{s['executed_collisions']} arm collisions; {s['setup']['wall_time_s']:.0f} s"
    )
    for name, path in sim.files.items():
        print(f"  {name}: {path}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "simulate", help="the closed loop learning online, with a plot and a Meshcat recording"
    )
    p.add_argument(
        "scenario_file",
        nargs="?",
        metavar="SCENARIO.yaml",
        help="a scenario file (ttdrake/config/scenarios/*.yaml); default: the embedded serve run",
    )
    p.add_argument(
        "--set",
        action="append",
        metavar="PATH=VALUE",
        help="override any scenario field, e.g. --set controller.planner.wind_up=false",
    )
    p.add_argument("--scenario", help="world.scenario: a name of ttdrake.scenarios")
    p.add_argument(
        "--world", choices=["paper", "realistic"], help="world.bounce: the world's bounces"
    )
    p.add_argument("--cameras", choices=["fast", "rendered"], help="plant.sim.cameras")
    p.add_argument(
        "--episodes", type=int, help=f"learning.episodes: balls (default {DEFAULT_EPISODES})"
    )
    p.add_argument(
        "--seed", type=int, help=f"learning.seed and plant.sim.seed (default {DEFAULT_SEED})"
    )
    p.add_argument("--gap", type=float, default=0.5, help="s between a landing and a launch")
    p.add_argument("--out", default="runs/simulate", help="output folder")
    p.add_argument(
        "--record", default="strokes.html", help="the recording (HTML), in --out unless absolute"
    )
    p.add_argument(
        "--record-episodes",
        type=int,
        nargs="+",
        default=None,
        metavar="K",
        help="balls to record, 1-based; negative from the end (default: 1 -2 -1)",
    )
    p.add_argument("--no-record", action="store_true", help="no recording")
    p.add_argument(
        "--meshcat", action="store_true", help="show every ball live in Meshcat (slower)"
    )
    p.add_argument("--every", type=int, default=1, help="a progress line every this many balls")
    p.add_argument(
        "--plant",
        choices=["sim", "hardware"],
        help="plant.kind: the simulated plant, or the KR6 over RSI and the cameras of "
        "plant.hardware (after a safety preamble: speed override robot.speed_scale, the arm "
        "at the ready pose, Ctrl-C ramps to rest and sends Stop)",
    )
    p.add_argument(
        "--full-speed",
        action="store_true",
        help="with --plant hardware: allow robot.speed_scale 1.0 (refused without it)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="go on with a run killed in --out: from the ball after its checkpoint, the same "
        "balls and learning as without the kill (the same settings are checked)",
    )
    p.set_defaults(func=run)
