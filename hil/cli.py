"""The ``hil`` command line: subcommands live in ``hil.commands.<name>``, each with ``register``."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from hil.errors import HilError

#: Subcommand modules in ``hil.commands``, in the order ``hil --help`` lists them.
COMMANDS = ("sim", "paper", "run", "plant", "vcu", "vcan", "decode", "replay", "validate")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every available subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="hil",
        description="Dual-motor EV torque-split harness: offline simulation, HIL over CAN, "
        "recording/replay, rerun and dyno validation.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"hil.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"hil.commands.{name}":
                continue  # not built yet
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``hil`` console script; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(levelname)s %(name)s: %(message)s",
    )
    if not getattr(args, "func", None):
        if args.command is None:
            # The embedded default: `hil` alone runs the main job.
            args = parser.parse_args(["run"] if "run" in sub_names(parser) else ["sim"])
        else:
            parser.print_help()
            return 2
    try:
        return int(args.func(args) or 0)
    except HilError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def sub_names(parser: argparse.ArgumentParser) -> list[str]:
    """Names of the registered subcommands."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return list(action.choices)
    return []


if __name__ == "__main__":
    sys.exit(main())
