"""Benchmark: what rerun logging costs (hil.rerun.log).

(a) whole ``hil sim`` processes on NEDC (after a warm-up of each), without rerun, with
    ``--rerun save`` (the native batch path, hil.rerun.native) and with ``--rerun save`` through
    rerun's Python layer; medians of N interleaved rounds and of the per-round ratios
    (target: logging adds < 10 %). Whole columns: one chunk per entity.
(b) live logging of one step (``StepLogger.log_step``, all trace columns: ~27 scalars) to a
    file sink, and to a file plus a gRPC viewer proxy hosted in this process; median of N
    repeats of S steps (target: < 1 ms/step), beside the plain ``rec.log(e, rr.Scalars(v))``
    loop it replaces.

Run ``python bench/bench_rerun.py [--repeats N] [--steps S] [--strategy NAME]``; prints Markdown.
"""

from __future__ import annotations

import argparse
import os
import resource
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

try:
    import hil  # noqa: F401
except ModuleNotFoundError:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import pandas as pd  # noqa: E402
import rerun as rr  # noqa: E402

from hil.rerun import log as rl  # noqa: E402
from hil.sim.offline import TRACE_COLUMNS  # noqa: E402


def _child(cmd: list[str], env: dict[str, str]) -> tuple[float, float]:
    """Wall and CPU (user + system) seconds of one whole child process."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def bench_sim(repeats: int, strategy: str, tmp: Path) -> dict[str, float]:
    """Whole ``hil sim`` processes on NEDC, interleaved: without rerun, with ``--rerun save``
    (native path, warm capture cache), and with ``--rerun save`` through rerun's Python layer
    (``HIL_RERUN_NATIVE=0``). Medians, and medians of the per-round ratios."""
    base = [sys.executable, "-m", "hil.cli", "sim", "--cycle", "nedc", "--strategy", strategy,
            "--no-compare", "--quiet"]  # fmt: skip
    env = {**os.environ, "HIL_CACHE_DIR": str(tmp / "cache")}
    variants = {
        "plain": ([*base, "--out", str(tmp / "p")], env),
        "native": ([*base, "--out", str(tmp / "n"), "--rerun", "save"], env),
        "python": ([*base, "--out", str(tmp / "y"), "--rerun", "save"],
                   {**env, "HIL_RERUN_NATIVE": "0"}),
    }  # fmt: skip
    for cmd, e in variants.values():  # warm-up: numba cache, rerun capture cache, page cache
        _child(cmd, e)
    runs: dict[str, list[tuple[float, float]]] = {k: [] for k in variants}
    for _ in range(repeats):
        for name, (cmd, e) in variants.items():
            runs[name].append(_child(cmd, e))
    out: dict[str, float] = {}
    for name, xs in runs.items():
        out[f"{name}_s"] = statistics.median(w for w, _ in xs)
        out[f"{name}_cpu_s"] = statistics.median(c for _, c in xs)
    for name in ("native", "python"):
        out[f"{name}_ratio"] = statistics.median(
            a[0] / b[0] for a, b in zip(runs[name], runs["plain"], strict=True)
        )
        out[f"{name}_cpu_ratio"] = statistics.median(
            a[1] / b[1] for a, b in zip(runs[name], runs["plain"], strict=True)
        )
    trace = pd.read_parquet(tmp / "p" / "trace.parquet")
    t_part = []
    for i in range(repeats):  # the rerun part alone, in this process: open + log_trace + close
        t0 = time.perf_counter()
        rec = rl.open_recording("hil", None, rl.RerunOptions(save=tmp / f"part{i}.rrd"), batch=True)
        rl.log_trace(rec, trace)
        rl.close_recording(rec)
        t_part.append(time.perf_counter() - t0)
    out["part_s"] = statistics.median(t_part)
    out["rows"] = len(trace)
    out["rrd_mb"] = (tmp / "n" / "run.rrd").stat().st_size / 1e6
    return out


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
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"## rerun logging cost (medians of {args.repeats} repeats)\n")
    print("| measurement | value | target |")
    print("|---|---:|---|")
    print(f"| (a) `hil sim` NEDC, {args.strategy}, no rerun (whole process) | {sim['plain_s']:.3f} s"
          f" wall, {sim['plain_cpu_s']:.3f} s CPU | |")  # fmt: skip
    for name, label in (("native", "`--rerun save`"),
                        ("python", "`--rerun save`, rerun's Python layer (HIL_RERUN_NATIVE=0)")):  # fmt: skip
        r, c = sim[f"{name}_ratio"], sim[f"{name}_cpu_ratio"]
        target = "< 1.10" if name == "native" else ""
        print(f"| (a) {label} ({sim['rrd_mb']:.1f} MB .rrd) | {sim[f'{name}_s']:.3f} s wall"
              f" ({100 * (r - 1):+.1f} %), {sim[f'{name}_cpu_s']:.3f} s CPU ({100 * (c - 1):+.1f} %)"
              f" | {target} |")  # fmt: skip
    part = sim["part_s"]
    print(f"| (a) rerun part alone: open + `log_trace` ({sim['rows']} rows) + close | {part:.3f} s"
          f" (+{100 * part / sim['plain_s']:.1f} % of the plain run) | |")  # fmt: skip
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
