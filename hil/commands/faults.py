"""``hil faults``: the fault campaign (hil.rig.campaign) on a cycle or a segment of it, with a
verdict table in Markdown, JSON and JUnit XML; exit 0 only if every case passes."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil.commands._common import add_config_arguments, config_argv, config_from_args, run_dir
from hil.errors import HilError

#: real-time runs play this much of the segment by default (wall time)
REALTIME_S = 40.0
#: a fault needs this much run after its start: window, hold, recovery, peer timeout
AFTER_FAULT_S = 10.0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "faults",
        help="fault campaign: standard faults on lock-step and real-time runs, verdict table",
        description="Run the standard fault set (every VCU input x drop/corrupt/freeze/repeat/"
        "delay/out-of-range, every VCU output x drop/corrupt, flood, VCU kill and pause, plant "
        "kill) against a lock-step and a real-time run beside their fault-free runs; write "
        "verdicts.md, verdicts.json and junit.xml. Pass criteria: docs/faults.md.",
    )
    add_config_arguments(p)
    g = p.add_argument_group("campaign")
    g.add_argument("--segment", metavar="START:END",
                   help="play only this part of the cycle, in s (default: the whole cycle)")  # fmt: skip
    g.add_argument("--duration", type=float, metavar="S", help="the same as --segment 0:S")
    g.add_argument("--realtime-duration", type=float, default=REALTIME_S, metavar="S",
                   help=f"real-time runs play the first S s of the segment (wall time; "
                   f"default {REALTIME_S:g})")  # fmt: skip
    g.add_argument("--at", type=float, metavar="S",
                   help="fault start, s into the segment (default: 1 s after the car first "
                   "has to move)")  # fmt: skip
    g.add_argument("--clocks", default="lockstep,realtime", metavar="LIST",
                   help="lockstep, realtime or both (default)")  # fmt: skip
    g.add_argument("--only", action="append", default=[], metavar="PATTERN",
                   help="run only cases whose name (or clock/name) matches, repeatable, globs "
                   "(e.g. 'drop:*', 'lockstep/kill:vcu')")  # fmt: skip
    g.add_argument("--extra", action="store_true",
                   help="also one case of each other fault kind: skip-counter, wrong-length, "
                   "force, unknown-id, restart:vcu")  # fmt: skip
    g.add_argument("--list", action="store_true", help="list the cases and exit")
    g.add_argument("--bus", metavar="SPEC",
                   help="bus of every case (default: a fresh python-can virtual channel per "
                   "case, plant and VCU as threads); a shared bus runs one case at a time")  # fmt: skip
    g.add_argument("--processes", action="store_true",
                   help="plant and VCU as two OS processes (hil plant / hil vcu) on --bus")  # fmt: skip
    g.add_argument("--jobs", type=int, metavar="N", help="lock-step cases at once (default: cores)")
    g.add_argument("--realtime-jobs", type=int, metavar="N",
                   help="real-time cases at once (default: 3 x cores; they mostly sleep)")  # fmt: skip
    g.add_argument("--out", metavar="DIR", help="output folder (default: recordings/faults-...)")
    p.set_defaults(func=run)


def _segment(args: argparse.Namespace, total_s: float) -> tuple[float, float]:
    if args.segment and args.duration is not None:
        raise HilError("--segment and --duration: give one of them")
    if args.duration is not None:
        start, end = 0.0, args.duration
    elif args.segment:
        a, sep, b = args.segment.partition(":")
        try:
            start, end = float(a), float(b)
        except ValueError:
            raise HilError(
                f"--segment {args.segment!r}: expected START:END in s, e.g. 0:120"
            ) from None
        if not sep:
            raise HilError(f"--segment {args.segment!r}: expected START:END in s, e.g. 0:120")
    else:
        start, end = 0.0, total_s
    if not 0 <= start < end:
        raise HilError(f"segment {start:g}:{end:g} s: expected 0 <= START < END")
    if end > total_s + 1e-9:
        raise HilError(f"segment end {end:g} s: past the cycle's end ({total_s:g} s)")
    return start, end


def _write_segment(cycle, start: float, end: float, path: Path) -> None:
    """The part [start, end] of a cycle as a time_s,speed_kmh CSV starting at 0."""
    import numpy as np
    import pandas as pd

    t = cycle.time_s
    inner = t[(t > start + 1e-9) & (t < end - 1e-9)]
    times = np.concatenate(([start], inner, [end]))
    speed = np.interp(times, t, cycle.speed_kmh)
    pd.DataFrame({"time_s": times - start, "speed_kmh": speed}).to_csv(path, index=False)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from hil.rig.campaign import (
        Setup,
        extra_cases,
        run_campaign,
        select_cases,
        standard_cases,
        write_reports,
    )

    cfg = config_from_args(args)
    clocks = [c.strip() for c in args.clocks.split(",") if c.strip()]
    for c in clocks:
        if c not in ("lockstep", "realtime"):
            raise HilError(f"--clocks {args.clocks!r}: expected lockstep, realtime or both")
    if args.processes and not args.bus:
        raise HilError("--processes: needs --bus (e.g. socketcan:vcan0)")
    cycle = cfg.cycle()
    start, end = _segment(args, float(cycle.time_s[-1]))
    rt_end = min(end, start + args.realtime_duration)
    if args.at is None:
        seg_t = cycle.time_s[(cycle.time_s >= start) & (cycle.time_s <= end)]
        seg_v = np.interp(seg_t, cycle.time_s, cycle.speed_kmh)
        moving = np.flatnonzero(seg_v > 0)
        at = (float(seg_t[moving[0]]) - start if moving.size else 0.0) + 1.0
    else:
        at = args.at
    at = round(at / cfg.dt_s) * cfg.dt_s
    need = at + AFTER_FAULT_S
    for clock, seg_end in (("lockstep", end), ("realtime", rt_end)):
        if clock in clocks and seg_end - start < need - 1e-9:
            raise HilError(
                f"{clock} runs play {seg_end - start:g} s: the faults at {at:g} s need "
                f"{need:g} s (window, hold, recovery, peer timeout); use a longer segment, "
                "--realtime-duration or an earlier --at"
            )
    cases = standard_cases(at, cfg.e2e, clocks, cfg.dt_s)
    if args.extra:
        cases += extra_cases(at, clocks)
    cases = select_cases(cases, args.only)
    if args.list:
        for c in cases:
            print(f"{c.id:<48} {c.faults[0]}")
        return 0
    out = Path(args.out) if args.out else run_dir("recordings", "faults", cfg.cycle_name,
                                                  cfg.strategy.name)  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    cycles = {"lockstep": out / "segment-lockstep.csv", "realtime": out / "segment-realtime.csv"}
    _write_segment(cycle, start, end, cycles["lockstep"])
    _write_segment(cycle, start, rt_end, cycles["realtime"])
    argv = config_argv(args)
    if "--cycle" in argv:
        i = argv.index("--cycle")
        del argv[i : i + 2]
    setup = Setup(config_path=cfg.source, overrides=dict(cfg.overrides),
                  cycles={k: str(v.resolve()) for k, v in cycles.items()}, out=str(out),
                  bus=args.bus, processes=args.processes, config_argv=tuple(argv))  # fmt: skip
    n_runs = len(cases) + len({c.clock for c in cases})
    print(f"hil faults: {len(cases)} cases + {n_runs - len(cases)} fault-free runs on "
          f"{cfg.cycle_name} {start:g}-{end:g} s (real time {start:g}-{rt_end:g} s), "
          f"faults at {at:g} s; output {out}", flush=True)  # fmt: skip
    done = [0]

    def progress(r) -> None:
        done[0] += 1
        name = r.case.id if r.case is not None else f"{r.clock}/fault-free"
        print(f"  [{done[0]}/{n_runs}] {name} ran ({r.wall_s:.1f} s, exit {r.exit_code})",
              flush=True)  # fmt: skip

    baselines, results = run_campaign(setup, cases, jobs=args.jobs,
                                      realtime_jobs=args.realtime_jobs, progress=progress)  # fmt: skip
    header = (f"{cfg.cycle_name} / {cfg.strategy.name}, segment {start:g}-{end:g} s "
              f"(real time {start:g}-{rt_end:g} s), faults at {at:g} s into the segment, "
              f"{'two processes on ' + args.bus if args.processes else (args.bus or 'virtual bus, threads')}.")  # fmt: skip
    paths = write_reports(out, baselines, results, cfg.e2e, header)
    print(paths["md"].read_text())
    failed = [r for r in results if not r.passed] + [b for b in baselines.values() if not b.passed]
    print(f"hil faults: {len(results) - sum(not r.passed for r in results)} of {len(results)} "
          f"cases pass; {paths['md']}, {paths['json']}, {paths['junit']}")  # fmt: skip
    if failed:
        print(f"error: {len(failed)} case(s) failed: "
              + ", ".join(r.case.id if r.case else f"{r.clock}/fault-free" for r in failed),
              file=sys.stderr)  # fmt: skip
        return 1
    return 0
