"""``ttdrake replay LOG --episode K --out ep.html``: one logged ball in Meshcat.

``LOG`` is a ``ttdrake simulate`` output folder or its ``episodes.jsonl``; ``--episode K`` is
the ball's number as the run printed it (1-based; negative counts from the end, -1 the last).
The HTML file shows what the robot saw (the estimated ball), planned (the predicted hit point,
the racket's planned path and pose at the hit) and did (the arm on its measured joints, the
true ball), from the ball's trace (``traces/episode_KKKK.npz`` beside the log,
``ttdrake.systems.replay``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def run(args: argparse.Namespace) -> int:
    from ttdrake.systems.replay import ReplayError, load_episode, write_replay

    try:
        result, trace = load_episode(args.log, args.episode)
    except ReplayError as exc:
        print(f"ttdrake replay: {exc}", file=sys.stderr)
        return 2
    log = Path(args.log)
    run_dir = log if log.is_dir() else log.parent
    out = Path(args.out) if args.out else run_dir / f"replay_ball_{result.index + 1:04d}.html"
    path = write_replay(result, trace, out)
    print(f"ball {result.index + 1} of {run_dir}: {path}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "replay", help="one logged ball of a simulate run in Meshcat (seen, planned, done)"
    )
    p.add_argument("log", metavar="LOG", help="a simulate --out folder or its episodes.jsonl")
    p.add_argument(
        "--episode",
        type=int,
        required=True,
        metavar="K",
        help="the ball, 1-based as the run printed it; negative from the end (-1: the last)",
    )
    p.add_argument(
        "--out", default=None, help="the HTML file (default: replay_ball_KKKK.html beside LOG)"
    )
    p.set_defaults(func=run)
