"""A helper process for ``hil sim --rerun``: it imports rerun (about a second) while the parent
simulates, then logs the trace file the parent names on its standard input, as whole columns.

Usage (by ``hil sim`` only): ``python -m hil.rerun_worker '{"save": ..., "spawn": ..., ...}'``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    spec = json.loads((argv or sys.argv[1:])[0])
    import pandas as pd

    from hil.rerun_log import RerunOptions, close_recording, log_trace, open_recording

    line = sys.stdin.readline().strip()
    if not line:  # the parent gave up (its run failed)
        return 1
    path = Path(line)
    trace = pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path)
    save = Path(spec["save"]) if spec.get("save") else None
    opts = RerunOptions(save=save, spawn=bool(spec.get("spawn")), connect=spec.get("connect"))
    rec = open_recording("hil", spec.get("recording_id"), opts)
    log_trace(rec, trace)
    close_recording(rec)
    return 0


if __name__ == "__main__":
    sys.exit(main())
