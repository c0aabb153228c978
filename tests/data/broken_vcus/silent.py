#!/usr/bin/env python3
"""A VCU that opens the bus and never answers; it also ignores SIGTERM (only SIGKILL ends it)."""

from __future__ import annotations

import argparse
import signal
import time

import can


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--bus", required=True)
    args = p.parse_args()
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    interface, _, channel = args.bus.partition(":")
    bus = can.Bus(interface=interface, channel=channel)
    print("silent_vcu: listening, never answering", flush=True)
    while True:  # reads the plant's frames and throws them away
        bus.recv(timeout=0.1)
        time.sleep(0.0)


if __name__ == "__main__":
    raise SystemExit(main())
