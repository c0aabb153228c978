"""Benchmark: the VCU's real-time period under a 50 % bus flood (issue 11).

Real-time HIL runs (plant and VCU as threads on python-can's virtual bus, the campaign's
setting) of the first S seconds of NEDC, alternately without and with ``flood@1+S,load=0.5``
(id 0x001, 50 % of 500 kbit/s: ~2 200 frames/s from 1 s to 3 s before the end, every one
received and counted as an unknown id by the VCU, and recorded). Per run: the VCU task's period jitter (median, p99, max of
|period - 100 ms|), its deadline misses (start late + compute > one period), the plant's
jitter p99, the VCU's safe-state steps and the flood frames sent. Reports the medians over the
repeats of each variant, and the host's load average, since real time on a shared host is
only as good as its scheduler.

Run ``python bench/bench_flood.py [--repeats N] [--duration S] [--strategy NAME]``; prints
Markdown and writes the numbers as JSON (``--json FILE``).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

try:
    import hil  # noqa: F401
except ModuleNotFoundError:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import pandas as pd  # noqa: E402

from hil.can.bus import parse_bus_spec  # noqa: E402
from hil.can.faults import parse_fault  # noqa: E402
from hil.rig.runner import run_threads  # noqa: E402
from hil.sim.config import load_config  # noqa: E402

KEYS = {
    "vcu_task_period_jitter_median_us": "VCU period jitter median, us",
    "vcu_task_period_jitter_p99_us": "VCU period jitter p99, us",
    "vcu_task_period_jitter_max_us": "VCU period jitter max, us",
    "vcu_task_deadline_misses": "VCU deadline misses",
    "plant_frame_period_jitter_p99_us": "plant period jitter p99, us",
    "vcu_safe_state_steps": "VCU safe-state steps",
    "plant_fallback_steps": "plant fallback steps",
    "plant_faults_bus_frames_sent": "flood frames sent",
    "vcu_unknown_id_frames": "flood frames the VCU received (unknown id)",
}


def one_run(cycle_csv: str, strategy: str, flood_s: float | None, out: Path, tag: str) -> dict:
    cfg = load_config(overrides={"cycle.name": cycle_csv, "strategy.name": strategy})
    faults = [parse_fault(f"flood@1+{flood_s:g},load=0.5")] if flood_s else []
    bus = parse_bus_spec(f"virtual:bench-flood-{os.getpid()}-{tag}")
    t0 = time.monotonic()
    code, s = run_threads(cfg, bus, "realtime", out, record="log", faults=faults)
    if code != 0:
        raise SystemExit(f"bench_flood: run {tag} ended with exit {code}")
    row = {k: s.get(k, 0) for k in KEYS}
    m = re.search(r"unknown id (\d+)", str(s.get("vcu_rx", "")))
    row["vcu_unknown_id_frames"] = int(m.group(1)) if m else 0
    row["wall_s"] = time.monotonic() - t0
    row["load1"] = os.getloadavg()[0]
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=30.0, help="s of NEDC per run (wall)")
    ap.add_argument("--strategy", default="anlpso")
    ap.add_argument("--json", metavar="FILE", help="also write the numbers as JSON")
    args = ap.parse_args(argv)
    cfg = load_config(overrides={"cycle.name": "nedc"})
    c = cfg.cycle()
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        keep = c.time_s <= args.duration
        seg = tmp / "nedc-segment.csv"
        pd.DataFrame({"time_s": c.time_s[keep], "speed_kmh": c.speed_kmh[keep]}).to_csv(
            seg, index=False
        )
        flood_s = args.duration - 3.0  # ends before the run does
        rows: dict[str, list[dict]] = {"no flood": [], "50 % flood": []}
        for i in range(args.repeats):  # interleaved: both see the same drift of the host
            for name, fl in (("no flood", None), ("50 % flood", flood_s)):
                r = one_run(str(seg), args.strategy, fl, tmp / f"{i}-{fl}", f"{i}-{bool(fl)}")
                rows[name].append(r)
                print(f"  {name:<10} #{i + 1}: jitter p99 {r['vcu_task_period_jitter_p99_us']:.0f} us,"
                      f" misses {r['vcu_task_deadline_misses']}, load {r['load1']:.1f}",
                      file=sys.stderr, flush=True)  # fmt: skip
    med = {n: {k: float(statistics.median(r[k] for r in rs)) for k in [*KEYS, "load1"]}
           for n, rs in rows.items()}  # fmt: skip
    print(f"# VCU period under a 50 % flood (real time, {args.duration:g} s of NEDC, "
          f"{args.strategy}, medians of {args.repeats} interleaved runs)\n")  # fmt: skip
    print("| | no flood | 50 % flood |")
    print("|---|---|---|")
    for k, label in [*KEYS.items(), ("load1", "host load average (1 min)")]:
        a, b = med["no flood"][k], med["50 % flood"][k]
        print(f"| {label} | {a:.4g} | {b:.4g} |")
    print(f"\nper run: {json.dumps({n: [{k: round(v, 1) for k, v in r.items()} for r in rs] for n, rs in rows.items()})}")  # fmt: skip
    if args.json:
        Path(args.json).write_text(json.dumps({"medians": med, "runs": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
