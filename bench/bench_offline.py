"""Offline speed: a full cycle per strategy (wall, medians over repeats) and the split decision's
latency per strategy (median and p99 over the operating points of a real cycle).

Run: ``python bench/bench_offline.py [--repeats 5]``. Prints Markdown tables. Not a test.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from hil.sim.config import load_config
from hil.sim.offline import simulate, with_strategy
from vcu_sim.strategies import STRATEGIES, make_strategy


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--cycle", default="nedc")
    args = ap.parse_args()
    cfg = load_config(overrides={"cycle.name": args.cycle})
    simulate(with_strategy(cfg, "anlpso"))  # warm the numba cache and imports

    print(f"## Full {args.cycle} offline, wall time per run (median of {args.repeats})\n")
    print("| strategy | median s | min s | max s | x real time | motor loss kWh |")
    print("|---|---|---|---|---|---|")
    ref_trace = None
    for name in STRATEGIES:
        c = with_strategy(cfg, name)
        walls = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            r = simulate(c)
            walls.append(time.perf_counter() - t0)
        if name == "optimal":
            ref_trace = r.trace
        w = np.array(walls)
        dur = r.summary["duration_s"]
        print(f"| {name} | {np.median(w):.3f} | {w.min():.3f} | {w.max():.3f} | "
              f"{dur / np.median(w):.0f} | {r.summary['motor_loss_kwh']:.4f} |")  # fmt: skip

    # Split decision latency on the cycle's real driving points.
    drive = ref_trace[ref_trace["mode"] == 1]
    pts = list(zip(drive["drive_torque_demand_nm"], drive["em1_speed_rpm"], strict=True))
    env = cfg.plant.motor.envelope
    print(f"\n## Split decision latency ({len(pts)} driving points of {args.cycle}, "
          "all repeats pooled)\n")  # fmt: skip
    print("| strategy | median us | p99 us | max us |")
    print("|---|---|---|---|")
    clock = time.perf_counter_ns
    for name in STRATEGIES:
        s = make_strategy(with_strategy(cfg, name).strategy, cfg.plant.motor.efficiency_map, env)
        lim = [env.drive_limit_nm(n) for _, n in pts]
        for (td, n), tm in zip(pts[:50], lim[:50], strict=True):
            s.alpha(td, n, n, tm, tm)
        ns = []
        for _ in range(args.repeats):
            for (td, n), tm in zip(pts, lim, strict=True):
                t0 = clock()
                s.alpha(td, n, n, tm, tm)
                ns.append(clock() - t0)
        us = np.array(ns) / 1000.0
        print(f"| {name} | {np.median(us):.2f} | {np.percentile(us, 99):.2f} | {us.max():.1f} |")


if __name__ == "__main__":
    main()
