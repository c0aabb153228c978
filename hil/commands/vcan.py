"""``hil vcan up|down [--name vcan0]``: create or delete a virtual SocketCAN interface (root)."""

from __future__ import annotations

import argparse

from hil.can import bus


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``vcan`` subcommand."""
    parser = subparsers.add_parser(
        "vcan",
        help="create (up) or delete (down) a virtual CAN interface (needs root)",
        description="Create and bring up, or delete, a SocketCAN vcan interface with `ip link` "
        "(loads the vcan kernel module first). Needs root and a kernel with vcan support.",
    )
    parser.add_argument(
        "action", choices=("up", "down"), help="up: create and bring up; down: delete"
    )
    parser.add_argument("--name", default="vcan0", help="interface name (default: vcan0)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Carry out ``hil vcan up|down``; returns the exit code (errors raise HilError)."""
    if args.action == "up":
        bus.vcan_up(args.name)
        print(f"{args.name} is up")
    elif bus.vcan_down(args.name):
        print(f"{args.name} deleted")
    else:
        print(f"{args.name} does not exist, nothing to do")
    return 0
