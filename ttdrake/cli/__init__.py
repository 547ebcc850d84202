"""The ``ttdrake`` command. Each subcommand lives in its own module of this package with a
``register`` hook. The command line is the only part of ``ttdrake/`` that imports
``ttdrake.systems`` and ``ttdrake.hardware``, and only inside the subcommands' functions (lazily):
the library itself stays free of Drake systems and drivers."""

from __future__ import annotations

import argparse
import importlib

from ttdrake.config.loader import ConfigError

# Modules that add a subcommand: each defines register(subparsers) and sets ``func`` on its
# parser. One line per module.
SUBCOMMAND_MODULES = [
    "ttdrake.cli.demo",
    "ttdrake.cli.learn",
    "ttdrake.cli.calibrate",
    "ttdrake.cli.rsi",
    "ttdrake.cli.simulate",
    "ttdrake.cli.replay",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ttdrake",
        description="Table-tennis robot stack: physics, learning, planning, hardware.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:  # a typo or a bad value in a configuration: one line, no trace
        parser.exit(2, f"ttdrake {args.command}: {exc}\n")
