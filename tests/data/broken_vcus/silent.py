#!/usr/bin/env python3
"""A VCU that opens the bus and never answers; it also ignores SIGTERM (only SIGKILL ends it)."""

from __future__ import annotations

import signal

signal.signal(signal.SIGTERM, signal.SIG_IGN)  # first of all, even before the imports

import argparse  # noqa: E402
import time  # noqa: E402

import can  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--bus", required=True)
    args = p.parse_args()
    interface, _, channel = args.bus.partition(":")
    bus = can.Bus(interface=interface, channel=channel)
    print("silent_vcu: listening, never answering", flush=True)
    while True:  # reads the plant's frames and throws them away
        bus.recv(timeout=0.1)
        time.sleep(0.0)


if __name__ == "__main__":
    raise SystemExit(main())
