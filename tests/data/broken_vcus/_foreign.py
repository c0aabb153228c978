"""Shared by the broken VCUs: examples/foreign_vcu.py imported by its path, and a main that
runs a (sub)class of its ForeignVcu with the example's command line plus a script's own flags."""

from __future__ import annotations

import argparse
import importlib.util
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

EXAMPLE = Path(__file__).resolve().parents[3] / "examples" / "foreign_vcu.py"


def load_example() -> ModuleType:
    spec = importlib.util.spec_from_file_location("foreign_vcu", EXAMPLE)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["foreign_vcu"] = mod  # dataclasses resolve annotations through sys.modules
    spec.loader.exec_module(mod)
    return mod


fv = load_example()


def main(make: Callable[..., object], add_flags: Callable[[argparse.ArgumentParser], None]) -> int:
    """Parse --bus and the script's flags, build the VCU with ``make(bus, db, stop, args)``,
    serve until END (exit 0), the plant stays silent (3) or SIGTERM (130)."""
    p = argparse.ArgumentParser()
    p.add_argument("--bus", required=True)
    add_flags(p)
    args = p.parse_args()
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    bus = fv.open_bus(args.bus)
    vcu = make(bus, fv.load_dbc(fv.DEFAULT_DBC), stop, args)
    try:
        vcu.run()
        print(vcu.summary())
        return 0
    except fv.PeerLost as exc:
        print(f"broken_vcu: {exc}", file=sys.stderr)
        return 3
    except fv.Stopped:
        print(f"broken_vcu: stopped after {vcu.steps} steps", file=sys.stderr)
        return 130
    finally:
        bus.shutdown()
