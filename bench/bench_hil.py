"""HIL throughput: a lock-step cycle over a bus, x real time (medians over repeats).

    python bench/bench_hil.py                         # virtual bus, threads (any machine)
    python bench/bench_hil.py --bus socketcan:vcan0   # two OS processes over vcan0
    scripts/vcan-vm -- python bench/bench_hil.py --bus socketcan:vcan0 --repeats 1

Prints a Markdown table. The offline run of the same cycle is measured in the same process for a
ratio that does not depend on how loaded the machine is. Not a test.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hil.sim.config import load_config
from hil.sim.offline import simulate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--bus", default="virtual:bench")
    ap.add_argument("--cycle", default="nedc")
    ap.add_argument("--strategy", default="anlpso")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    cfg = load_config(overrides={"cycle.name": args.cycle, "strategy.name": args.strategy})
    off = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        r = simulate(cfg)
        off.append(time.perf_counter() - t0)
    sim_s = r.summary["duration_s"]
    hil_wall, hil_x, proc_wall = [], [], []
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory() as d:
            cmd = [sys.executable, "-m", "hil.cli", "run", "--bus", args.bus, "--cycle", args.cycle,
                   "--strategy", args.strategy, "--out", d, "--record", "none"]  # fmt: skip
            t0 = time.perf_counter()
            p = subprocess.run(cmd, capture_output=True, text=True)
            proc_wall.append(time.perf_counter() - t0)
            if p.returncode != 0:
                sys.exit(f"hil run failed: {p.stderr.strip().splitlines()[-1:]}")
            s = json.loads((Path(d) / "summary.json").read_text())
            hil_wall.append(s["hil_wall_s"])
            hil_x.append(s["x_real_time"])
    mode = "threads, one process" if args.bus.startswith("virtual") else "two processes"
    print(f"## Lock-step HIL, {args.cycle} ({sim_s:.0f} s simulated), {args.strategy}, "
          f"{args.bus} ({mode}), {args.repeats} repeats\n")  # fmt: skip
    print("| measure | median | min | max |")
    print("|---|---|---|---|")
    for name, vals in (("HIL loop wall s", hil_wall), ("HIL x real time", hil_x),
                       ("whole `hil run` process wall s (imports included)", proc_wall),
                       ("offline simulate wall s (same machine)", off)):  # fmt: skip
        v = np.asarray(vals)
        print(f"| {name} | {np.median(v):.2f} | {v.min():.2f} | {v.max():.2f} |")
    print(f"\nHIL loop / offline wall ratio: {np.median(hil_wall) / np.median(off):.1f}")


if __name__ == "__main__":
    main()
