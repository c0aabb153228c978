"""Benchmark: what rerun logging costs (hil.rerun_log).

(a) ``hil sim`` on NEDC in-process (after a warm-up run), with and without ``--rerun save``;
    median wall time of N interleaved repeats each, and the ratio within this one run
    (target: logging adds < 10 %). The batch path sends whole columns, one ``send_columns`` per
    entity.
(b) live logging of one step (``StepLogger.log_step``, all trace columns: ~27 scalars) to a
    file sink, and to a file plus a gRPC viewer proxy hosted in this process; median of N
    repeats of S steps (target: < 1 ms/step), beside the plain ``rec.log(e, rr.Scalars(v))``
    loop it replaces.

Run ``python bench/bench_rerun.py [--repeats N] [--steps S] [--strategy NAME]``; prints Markdown.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import socket
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

try:
    import hil  # noqa: F401
except ModuleNotFoundError:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import pandas as pd  # noqa: E402
import rerun as rr  # noqa: E402

from hil import rerun_log as rl  # noqa: E402
from hil.cli import main as hil_main  # noqa: E402
from hil.offline import TRACE_COLUMNS  # noqa: E402


def _quiet(fn: Callable[[], object]) -> tuple[float, float]:
    """Wall and process CPU time (all threads) of ``fn()``, its stdout swallowed."""
    with contextlib.redirect_stdout(io.StringIO()):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        return time.perf_counter() - t0, time.process_time() - c0


def bench_sim(repeats: int, strategy: str, tmp: Path) -> dict[str, float]:
    """Median wall time of ``hil sim`` on NEDC without and with ``--rerun save``."""
    base = ["sim", "--cycle", "nedc", "--strategy", strategy, "--no-compare", "--quiet"]

    def plain(i: int) -> tuple[float, float]:
        return _quiet(lambda: hil_main([*base, "--out", str(tmp / f"p{i}")]))

    def saved(i: int) -> tuple[float, float]:
        rrd = tmp / f"r{i}" / "run.rrd"
        return _quiet(lambda: hil_main([*base, "--out", str(tmp / f"r{i}"), "--rerun", "save", str(rrd)]))  # fmt: skip

    plain(-1), saved(-1)  # warm-up: imports, JIT, caches
    t_plain, t_saved = [], []
    for i in range(repeats):
        t_plain.append(plain(i))
        t_saved.append(saved(i))
    size = (tmp / "r0" / "run.rrd").stat().st_size
    trace = pd.read_parquet(tmp / "p0" / "trace.parquet")
    t_part = []
    for i in range(repeats):  # the rerun part alone: open + log_trace + close
        t0 = time.perf_counter()
        rec = rl.open_recording("hil", None, rl.RerunOptions(save=tmp / f"part{i}.rrd"))
        rl.log_trace(rec, trace)
        rl.close_recording(rec)
        t_part.append(time.perf_counter() - t0)
    return {
        "plain_s": statistics.median(w for w, _ in t_plain),
        "saved_s": statistics.median(w for w, _ in t_saved),
        "plain_cpu_s": statistics.median(c for _, c in t_plain),
        "saved_cpu_s": statistics.median(c for _, c in t_saved),
        "part_s": statistics.median(t_part),
        "rows": len(trace),
        "rrd_mb": size / 1e6,
    }


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def bench_step(
    repeats: int, steps: int, tmp: Path, *, grpc: bool, naive: bool = False
) -> tuple[float, float]:
    """Median wall and calling-thread CPU seconds per logged step (all trace columns)."""
    proxy = None
    connect = None
    if grpc:
        port = _free_port()
        proxy = rr.RecordingStream("bench_viewer_proxy")
        proxy.set_sinks(rr.GrpcServerSink(bind_ip="127.0.0.1", port=port))
        connect = f"127.0.0.1:{port}"
        time.sleep(0.3)
    opts = rl.RerunOptions(save=tmp / f"step-{grpc}-{naive}.rrd", connect=connect)
    rec = rl.open_recording("bench", None, opts)
    row = {c: 1.0 + i for i, c in enumerate(TRACE_COLUMNS) if c != "time_s"}
    logger = rl.StepLogger(rec)
    channels = [(c, rl.TRACE_ENTITIES[c]) for c in row if c in rl.TRACE_ENTITIES]

    def one(k: int) -> None:
        if naive:
            rec.set_time(rl.TIMELINE, duration=k * 0.1)
            for c, e in channels:
                rec.log(e, rr.Scalars(row[c]))
        else:
            logger.log_step(k * 0.1, row)

    for k in range(100):  # warm-up
        one(k)
    wall, cpu = [], []
    k = 100
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.thread_time()
        for _ in range(steps):
            one(k)
            k += 1
        wall.append((time.perf_counter() - t0) / steps)
        cpu.append((time.thread_time() - c0) / steps)
    rl.close_recording(rec)
    if proxy is not None:
        proxy.disconnect()
    return statistics.median(wall), statistics.median(cpu)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--steps", type=int, default=1000, help="steps per repeat in (b)")
    ap.add_argument("--strategy", default="anlpso", help="strategy of the sim runs in (a)")
    args = ap.parse_args(argv)
    n_scalars = sum(1 for c in TRACE_COLUMNS if c in rl.TRACE_ENTITIES)
    with tempfile.TemporaryDirectory(prefix="bench_rerun_") as d:
        tmp = Path(d)
        sim = bench_sim(args.repeats, args.strategy, tmp)
        file_only = bench_step(args.repeats, args.steps, tmp, grpc=False)
        with_grpc = bench_step(args.repeats, args.steps, tmp, grpc=True)
        naive = bench_step(args.repeats, args.steps, tmp, grpc=False, naive=True)
    ratio = sim["saved_s"] / sim["plain_s"]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"## rerun logging cost (medians of {args.repeats} repeats)\n")
    print("| measurement | value | target |")
    print("|---|---:|---|")
    cpu_ratio = sim["saved_cpu_s"] / sim["plain_cpu_s"]
    print(f"| (a) `hil sim` NEDC, {args.strategy}, no rerun | {sim['plain_s']:.3f} s wall,"
          f" {sim['plain_cpu_s']:.3f} s CPU | |")  # fmt: skip
    print(f"| (a) same with `--rerun save` ({sim['rrd_mb']:.1f} MB .rrd) | {sim['saved_s']:.3f} s"
          f" wall, {sim['saved_cpu_s']:.3f} s CPU | |")  # fmt: skip
    print(f"| (a) ratio with / without, wall | {ratio:.3f} ({100 * (ratio - 1):+.1f} %) | < 1.10 |")
    print(f"| (a) ratio with / without, CPU | {cpu_ratio:.3f} ({100 * (cpu_ratio - 1):+.1f} %)"
          " | < 1.10 |")  # fmt: skip
    part = sim["part_s"]
    print(f"| (a) rerun part alone: open + `log_trace` ({sim['rows']} rows) + close | {part:.3f} s"
          f" (+{100 * part / sim['plain_s']:.1f} % of the plain run) | < 10 % |")  # fmt: skip
    for label, (wall, cpu) in (
        (f"`StepLogger.log_step`, {n_scalars} scalars, file sink", file_only),
        ("same, file + gRPC viewer proxy", with_grpc),
        ("reference: `rec.log(e, rr.Scalars(v))` per entity", naive),
    ):
        target = "" if label.startswith("reference") else "< 1 ms"
        print(f"| (b) {label} | {1e3 * wall:.3f} ms/step wall, {1e3 * cpu:.3f} ms CPU | {target} |")
    print(
        f"\n{n_scalars} scalars per step; {args.steps} steps per repeat in (b); CPU is the calling"
        f" thread's (rerun encodes and writes on its own threads); load average {load:.1f} on"
        f" {os.cpu_count()} CPUs."
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
