"""Sweep engine throughput and per-case overhead, measured in one run.

A 40-case NEDC sweep (ANLPSO, 40 vehicle masses: each case builds its own configuration and has
its own seed) runs on the local engine
with one worker, then with every core. Throughput is cases per second of sweep time after the
workers are warm (their start and warm-up are shown apart). The per-case overhead is
everything but the simulation: the one-worker sweep time per case minus the mean time inside
``simulate`` (``sim_wall_s``), against that simulate time (an in-process run is shown too).

Run: ``python bench/bench_sweep.py [--cases 40] [--workers N]``. Prints Markdown; exits 1 if
a target (>= 1.8x throughput, < 5 % overhead) is missed. Not a test.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from hil.sim.config import load_config
from hil.sim.offline import simulate
from hil.sweep.engines import LocalEngine
from hil.sweep.run import run_sweep
from hil.sweep.spec import spec_from_cli


def _sweep(workers: int, n: int, tmp: Path) -> tuple[float, float, np.ndarray]:
    # a config value per case (not seed replicates): every case builds its own configuration
    spec = spec_from_cli([f"vehicle.mass_kg=1900:2100:{n}"], cycles="nedc", strategies="anlpso",
                         name=f"bench{workers}")  # fmt: skip
    eng = LocalEngine(workers)
    try:
        res = run_sweep(spec, tmp / f"w{workers}", eng, progress=False, fresh=True)
    finally:
        eng.close()
    assert res.n_run == n
    return res.elapsed_s, res.warm_s, res.table["sim_wall_s"].to_numpy()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--cases", type=int, default=40)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    cfg = load_config(overrides={"cycle.name": "nedc", "strategy.name": "anlpso"})
    simulate(cfg)  # warm this process too
    inproc = []
    for seed in range(5):
        t0 = time.perf_counter()
        simulate(cfg.with_overrides({"strategy.seed": seed}))
        inproc.append(time.perf_counter() - t0)
    run_s = float(np.median(inproc))
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as d:
        e1, w1, sim1 = _sweep(1, args.cases, Path(d))
        en, wn, _ = _sweep(args.workers, args.cases, Path(d))
    load1 = os.getloadavg()[0]
    thr1, thrn = args.cases / e1, args.cases / en
    ratio = thrn / thr1
    per_case = e1 / args.cases
    overhead = per_case - float(sim1.mean())
    share = overhead / float(sim1.mean()) * 100  # against the run in the same conditions
    print(f"## {args.cases}-case NEDC ANLPSO sweep (vehicle.mass_kg axis), local engine\n")
    print(f"{os.cpu_count()} cores; load average {load0:.1f} before, {load1:.1f} after (other "
          "processes share the cores: a load above the core count lowers the ratio)\n")  # fmt: skip
    print("| workers | sweep s | cases/s | start + warm-up s |\n|---|---|---|---|")
    print(f"| 1 | {e1:.2f} | {thr1:.3f} | {w1:.2f} |")
    print(f"| {args.workers} | {en:.2f} | {thrn:.3f} | {wn:.2f} |")
    print(f"\nthroughput ratio {args.workers} : 1 workers = **{ratio:.2f}x** (target >= 1.8x)")
    print(f"\none NEDC ANLPSO run in process: {run_s:.3f} s (median of 5); in a warm worker: "
          f"{sim1.mean():.3f} s inside simulate, {per_case:.3f} s per case")  # fmt: skip
    print(f"per-case overhead {overhead * 1000:.1f} ms = **{share:.2f} %** of a NEDC run "
          "(target < 5 %)")  # fmt: skip
    return 0 if ratio >= 1.8 and share < 5.0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
