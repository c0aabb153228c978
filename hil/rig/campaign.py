"""The fault campaign (``hil faults``): a standard set of faults, each run against a lock-step
and a real-time HIL run beside a fault-free run of the same clock, measured and judged.

A case is one fault on one clock. Its run folder is an ordinary ``hil run`` folder (bus.log,
run.json, trace.parquet, summary.json, faults.csv). From it the campaign reads: which receiver
saw the fault first and with what E2E status (the VCU's ``vcu_e2e_events``, the plant's
``e2e_status_<message>`` trace columns), the reaction (VCU safe state, plant fallback, held
values, nothing), when the consumer used the message again, the speed and battery energy
against the fault-free run, and the frames each side sent against the frames in bus.log. The
pass criteria per fault kind are :data:`CRITERIA` (docs/faults.md shows the same table,
:func:`criteria_markdown`), with the numbers from the vehicle TOML's ``[e2e]``.

Independent cases run in parallel (a process pool, each case on its own virtual channel);
real-time cases first (they mostly sleep, so more of them share the cores), lock-step ones
after (CPU-bound, one per core).
"""

from __future__ import annotations

import contextlib
import fnmatch
import itertools
import json
import math
import multiprocessing
import os
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hil.can.codec import load_dbc
from hil.can.faults import parse_fault
from hil.can.supervision import E2EParams, FrameStatus
from hil.errors import HilError
from hil.logs.rundir import write_json
from hil.rig.nodes import PLANT_MESSAGES, SYNC, VCU_INPUT_MESSAGES, VCU_MESSAGES
from hil.sim.config import RunConfig, load_config

__all__ = [
    "CLOCKS",
    "CRITERIA",
    "Case",
    "CaseResult",
    "Criterion",
    "Setup",
    "criteria_markdown",
    "evaluate",
    "extra_cases",
    "out_of_range_signal",
    "run_campaign",
    "select_cases",
    "standard_cases",
    "write_reports",
]

CLOCKS = ("lockstep", "realtime")
#: campaign node options: a lock-step answer is late after this (the VCU may be paused)
COMMAND_TIMEOUT_S = 0.5
#: a side silent this long is lost (both sides; long enough for the pause)
PEER_TIMEOUT_S = 5.0
PAUSE_S = 2.5
FLOOD_S = 5.0
WINDOW_S = 1.0
_OK = ("OK", "OK_SOME_LOST")
_EPS = 1e-6


# --------------------------------------------------------------------------------------------
# pass criteria


@dataclass(frozen=True)
class Criterion:
    """What a fault kind must do to pass. Numbers are in periods of the faulted message
    (``recover_param`` + ``recover_extra``: an ``[e2e]`` parameter name, or "" for 0)."""

    key: str
    injected: str  # how the campaign injects it
    detector: str  # vcu | plant | none: the receiver that must see it
    reaction: str  # safe state | fallback | held | tolerated | stopped
    hold: bool  # the last value is held exactly hold_periods periods before the reaction
    recover_param: str = ""
    recover_extra: int | None = 0  # None: nothing to recover from
    end: str = "window end"  # where recovery is counted from
    speed_bound_kmh: float | None = None  # max speed deviation against the fault-free run
    note: str = ""

    def recover_periods(self, p: E2EParams) -> int | None:
        """Periods after the fault's end by which the consumer uses the message again."""
        if self.recover_extra is None:
            return None
        return (getattr(p, self.recover_param) if self.recover_param else 0) + self.recover_extra

    def recover_text(self, p: E2EParams) -> str:
        n = self.recover_periods(p)
        if n is None:
            return "-"
        if not self.recover_param:
            return f"{n}"
        extra = f" + {self.recover_extra}" if self.recover_extra else ""
        return f"{self.recover_param}{extra} = {n}"


#: the pass criteria, one row per fault kind of the campaign (docs/faults.md has this table)
CRITERIA: dict[str, Criterion] = {c.key: c for c in (
    Criterion("drop", "drop:M@T+1 (VCU input M)", "vcu", "safe state", True,
              "min_ok_state_invalid"),
    Criterion("corrupt-once", "corrupt-crc:M@T (one frame)", "vcu", "held", False, "", 1,
              end="the frame", speed_bound_kmh=2.0,
              note="a single corrupt frame costs no safe-state step"),
    Criterion("corrupt", "corrupt-crc:M@T+1", "vcu", "safe state", True, "min_ok_state_invalid"),
    Criterion("freeze-counter", "freeze-counter:M@T+1", "vcu", "safe state", True,
              "min_ok_state_invalid", note="REPEATED frames are not valid: held, then safe state"),
    Criterion("repeat", "repeat:M@T+1 (stale frame)", "vcu", "safe state", True,
              "min_ok_state_invalid"),
    Criterion("delay", "delay:M@T+1,ms=timeout+period", "vcu", "safe state", True,
              "min_ok_state_invalid", end="window end + delay",
              note="detected by the gap (NO_NEW_DATA, TIMEOUT); delayed frames with a continuous "
              "counter are accepted after the timeout (E2E cannot see age)"),
    Criterion("out-of-range", "out-of-range:M.S@T+1 (S: DBC range narrower than its bits)",
              "vcu", "safe state", True, "min_ok_state_invalid"),
    Criterion("out-of-range-undetectable", "out-of-range:M.S@T+1 (all ones inside the range)",
              "none", "tolerated", False, recover_extra=None, speed_bound_kmh=2.0,
              note="no plausibility check can see it; the deviation stays bounded"),
    Criterion("output-drop", "drop:VCU_TorqueCmd/BrakeCmd/Status@T+1", "plant", "fallback", True,
              "min_ok_state_invalid"),
    Criterion("output-corrupt", "corrupt-crc:VCU_TorqueCmd/BrakeCmd/Status@T+1", "plant",
              "fallback", True, "min_ok_state_invalid"),
    Criterion("info-drop", "drop:VCU_Demand@T+1", "plant", "held", False, recover_extra=None,
              speed_bound_kmh=0.5, note="VCU_Demand is information only: held, then left out; "
              "nothing actuates it, so no fallback"),
    Criterion("info-corrupt", "corrupt-crc:VCU_Demand@T+1", "plant", "held", False,
              recover_extra=None, speed_bound_kmh=0.5),
    Criterion("flood", f"flood@T+{FLOOD_S:g},load=0.5 (50 % of 500 kbit/s, id 0x001)", "none",
              "tolerated", False, recover_extra=None, speed_bound_kmh=2.0,
              note="receivers count the foreign frames; no safe state, no fallback (a late "
              "frame may be held)"),
    Criterion("kill-vcu", "kill:vcu@T", "plant", "stopped", True, recover_extra=None,
              note=f"held, fallback, then the plant stops: VCU silent for the peer timeout "
              f"({PEER_TIMEOUT_S:g} s), exit 3, run.json interrupted"),
    Criterion("pause-vcu", f"pause:vcu@T+{PAUSE_S:g} (SIGSTOP, then SIGCONT)", "plant",
              "fallback", True, "min_ok_state_invalid", end="resume"),
    # the other kinds of the fault format (hil faults --extra)
    Criterion("skip-counter", "skip-counter:M@T+1,by=5", "vcu", "safe state", True,
              "min_ok_state_invalid", 1,
              note="every frame WRONG_SEQUENCE; after the timeout one in a while is taken as a "
              "resync, not enough to be VALID; after the fault one more resync frame"),
    Criterion("wrong-length", "wrong-length:M@T+1,dlc=6", "vcu", "safe state", True,
              "min_ok_state_invalid"),
    Criterion("force", "force:BMS_Status.soc@T+1,value=0.05", "none", "tolerated", False,
              recover_extra=None,
              note="a plausible wrong value passes every check (E2E protects the transport, not "
              "the meaning): the VCU acts on it; checked: the value is on the wire in the window"),
    Criterion("unknown-id", "unknown-id@T+5,id=0x7ff,rate_hz=100", "none", "tolerated", False,
              recover_extra=None, speed_bound_kmh=0.5, note="counted as unknown id, ignored"),
    Criterion("restart-vcu", "restart:vcu@T (SIGKILL, started again)", "plant", "held/fallback",
              True, "min_ok_state_invalid", 1, end="the new VCU's first frame",
              note="held, and fallback if the new VCU takes longer than the hold; its counters "
              "start at 0: a resync (WRONG_SEQUENCE or a timeout) first"),
    Criterion("kill-plant", "kill:plant@T", "vcu", "stopped", False, recover_extra=None,
              note="run.json interrupted (killed); the VCU stops on its peer timeout, exit 3; "
              "in real time it is in safe state from hold_periods after the last frame"),
)}  # fmt: skip


def criteria_markdown(p: E2EParams, cycle_s: float = 0.1) -> str:
    """The pass-criteria table (Markdown) with the numbers of ``p`` (docs/faults.md)."""
    timeout_ms = p.timeout_cycles * cycle_s * 1e3
    det = f"<= {timeout_ms + cycle_s * 1e3:g} ms"
    rows = [
        "| kind | injected | detected by | within | reaction | held | recovered within "
        "(periods after) | speed bound |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for c in CRITERIA.values():
        rows.append(
            f"| {c.key} | `{c.injected}` | {c.detector} | {det if c.detector != 'none' else '-'} "
            f"| {c.reaction} | {f'{p.hold_periods} periods' if c.hold else '-'} "
            f"| {c.recover_text(p)}{f' ({c.end})' if c.recover_periods(p) is not None else ''} "
            f"| {'-' if c.speed_bound_kmh is None else f'{c.speed_bound_kmh:g} km/h'} |"
        )
    return "\n".join(rows)


# --------------------------------------------------------------------------------------------
# cases


@dataclass(frozen=True)
class Case:
    """One fault on one clock."""

    name: str  # e.g. drop:DYNO_Driver
    clock: str
    criterion: str  # key of CRITERIA
    faults: tuple[str, ...]  # fault specs
    message: str | None  # the message whose receiver must see it (None: any / bus)
    start_s: float
    end_s: float  # where recovery is counted from (for a pause: set from the run)

    @property
    def id(self) -> str:
        return f"{self.clock}/{self.name}"

    @property
    def slug(self) -> str:
        return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in self.name)


def out_of_range_signal(message: str) -> tuple[str, bool]:
    """The signal of ``message`` whose raw all-ones value the campaign sends, and whether a
    receiver can see it (its DBC range is narrower than its bits). The first detectable signal,
    else the first payload signal."""
    msg = load_dbc().get_message_by_name(message)
    payload = [s for s in msg.signals if not s.name.endswith(("_crc", "_counter"))]
    for s in payload:
        raw = -1 if s.is_signed else (1 << s.length) - 1
        v = raw * s.scale + s.offset
        if (
            s.minimum is not None
            and s.maximum is not None
            and not (s.minimum - s.scale / 2 <= v <= s.maximum + s.scale / 2)
        ):
            return s.name, True
    return payload[0].name, False


def standard_cases(at_s: float, params: E2EParams, clocks: Sequence[str] = CLOCKS,
                   cycle_s: float = 0.1) -> list[Case]:  # fmt: skip
    """The standard set on each clock: every VCU input message x {drop 1 s, corrupt CRC once,
    corrupt CRC 1 s, freeze counter, stale repeat, delay past its timeout, out of range}, every
    VCU output x {drop, corrupt}, a 50 % flood, VCU kill, VCU pause, plant kill."""
    t = round(at_s, 3)
    w = WINDOW_S
    delay_ms = round((params.timeout_cycles + 1) * cycle_s * 1e3)
    out: list[Case] = []
    for clock in clocks:

        def add(name: str, crit: str, spec: str, message: str | None, end: float,
                clock: str = clock) -> None:  # fmt: skip
            out.append(Case(name, clock, crit, (spec,), message, t, end))

        for m in VCU_INPUT_MESSAGES:
            add(f"drop:{m}", "drop", f"drop:{m}@{t:g}+{w:g}", m, t + w)
            add(f"corrupt-once:{m}", "corrupt-once", f"corrupt-crc:{m}@{t:g}", m, t + cycle_s)
            add(f"corrupt:{m}", "corrupt", f"corrupt-crc:{m}@{t:g}+{w:g}", m, t + w)
            add(f"freeze-counter:{m}", "freeze-counter", f"freeze-counter:{m}@{t:g}+{w:g}", m,
                t + w)  # fmt: skip
            add(f"repeat:{m}", "repeat", f"repeat:{m}@{t:g}+{w:g}", m, t + w)
            add(f"delay:{m}", "delay", f"delay:{m}@{t:g}+{w:g},ms={delay_ms}", m,
                t + w + delay_ms / 1e3)  # fmt: skip
            sig, seen = out_of_range_signal(m)
            add(f"out-of-range:{m}.{sig}", "out-of-range" if seen else "out-of-range-undetectable",
                f"out-of-range:{m}.{sig}@{t:g}+{w:g}", m, t + w)  # fmt: skip
        for m in VCU_MESSAGES:
            info = m == "VCU_Demand"
            add(f"drop:{m}", "info-drop" if info else "output-drop", f"drop:{m}@{t:g}+{w:g}", m,
                t + w)  # fmt: skip
            add(f"corrupt:{m}", "info-corrupt" if info else "output-corrupt",
                f"corrupt-crc:{m}@{t:g}+{w:g}", m, t + w)  # fmt: skip
        add("flood", "flood", f"flood@{t:g}+{FLOOD_S:g},load=0.5", None, t + FLOOD_S)
        add("kill:vcu", "kill-vcu", f"kill:vcu@{t:g}", None, t)
        add("pause:vcu", "pause-vcu", f"pause:vcu@{t:g}+{PAUSE_S:g}", None, t + PAUSE_S)
        add("kill:plant", "kill-plant", f"kill:plant@{t:g}", None, t)
    for c in out:
        for s in c.faults:
            parse_fault(s)  # a spec the format cannot read is a bug here, not the user's
    return out


def extra_cases(at_s: float, clocks: Sequence[str] = CLOCKS) -> list[Case]:
    """One case of each fault kind the standard set leaves out: skip-counter, wrong-length,
    force, unknown-id and a VCU restart."""
    t = round(at_s, 3)
    w = WINDOW_S
    out = []
    for clock in clocks:
        out += [
            Case("skip-counter:BMS_Status", clock, "skip-counter",
                 (f"skip-counter:BMS_Status@{t:g}+{w:g},by=5",), "BMS_Status", t, t + w),
            Case("wrong-length:MCU1_Status", clock, "wrong-length",
                 (f"wrong-length:MCU1_Status@{t:g}+{w:g},dlc=6",), "MCU1_Status", t, t + w),
            Case("force:BMS_Status.soc", clock, "force",
                 (f"force:BMS_Status.soc@{t:g}+{w:g},value=0.05",), "BMS_Status", t, t + w),
            Case("unknown-id", clock, "unknown-id", (f"unknown-id@{t:g}+{FLOOD_S:g},id=0x7ff",),
                 None, t, t + FLOOD_S),
            Case("restart:vcu", clock, "restart-vcu", (f"restart:vcu@{t:g}",), None, t, t),
        ]  # fmt: skip
    return out


def select_cases(cases: Sequence[Case], only: Sequence[str]) -> list[Case]:
    """The cases whose name or clock/name matches one of the glob patterns ``only`` (all if
    none); HilError when a pattern matches nothing."""
    if not only:
        return list(cases)
    keep = []
    for pat in only:
        hit = [c for c in cases if fnmatch.fnmatchcase(c.name, pat)
               or fnmatch.fnmatchcase(c.id, pat)]  # fmt: skip
        if not hit:
            names = ", ".join(sorted({c.name for c in cases}))
            raise HilError(f"--only {pat!r}: matches no case (cases: {names})")
        keep += [c for c in hit if c not in keep]
    return [c for c in cases if c in keep]


# --------------------------------------------------------------------------------------------
# running


@dataclass(frozen=True)
class Setup:
    """What every case of a campaign shares: the configuration (as a TOML path and overrides,
    rebuilt in each worker), the cycle segment of each clock (CSV files), the bus."""

    config_path: str
    overrides: dict[str, Any]
    cycles: dict[str, str]  # clock -> cycle CSV
    out: str
    bus: str | None = None  # None: a fresh virtual channel per case (threads)
    processes: bool = False  # plant and VCU as two OS processes (hil plant / hil vcu)
    config_argv: tuple[str, ...] = ()  # the configuration as options, for --processes
    command_timeout_s: float = COMMAND_TIMEOUT_S
    peer_timeout_s: float = PEER_TIMEOUT_S

    def config(self, clock: str) -> RunConfig:
        return load_config(self.config_path, {**self.overrides, "cycle.name": self.cycles[clock]})


@dataclass
class CaseResult:
    """One run (a case, or a clock's fault-free run with ``case`` None) and its measures."""

    clock: str
    case: Case | None
    run_dir: str
    exit_code: int
    wall_s: float
    stderr: str = ""
    measures: dict[str, Any] = field(default_factory=dict)
    checks: list[tuple[str, bool, str]] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(ok for _, ok, _ in self.checks)


def _run_one(setup: Setup, clock: str, case: Case | None, channel_tag: str) -> CaseResult:
    """Run one case (or the baseline) in this process; stderr of the run kept in the result."""
    from hil.can.bus import parse_bus_spec
    from hil.rig.runner import run_processes, run_threads

    name = case.slug if case is not None else "baseline"
    out = Path(setup.out) / clock / name
    out.mkdir(parents=True, exist_ok=True)
    faults = [parse_fault(s) for s in case.faults] if case is not None else []
    cfg = setup.config(clock)
    t0 = time.monotonic()
    with _output_to(out):
        if setup.processes:
            import threading

            spec = parse_bus_spec(setup.bus or "socketcan:vcan0")
            argv = [*setup.config_argv, "--cycle", setup.cycles[clock]]
            code, _ = run_processes(
                argv, spec, clock, out, record="log", stop=threading.Event(), faults=faults,
                plant_argv=["--command-timeout", f"{setup.command_timeout_s:g}",
                            "--peer-timeout", f"{setup.peer_timeout_s:g}"],
                vcu_argv=["--peer-timeout", f"{setup.peer_timeout_s:g}"],
            )  # fmt: skip
        else:
            spec = parse_bus_spec(setup.bus or f"virtual:faults-{channel_tag}")
            code, _ = run_threads(
                cfg, spec, clock, out, record="log", faults=faults,
                plant_kw={"command_timeout_s": setup.command_timeout_s,
                          "peer_timeout_s": setup.peer_timeout_s},
                vcu_kw={"peer_timeout_s": setup.peer_timeout_s},
            )  # fmt: skip
    wall = time.monotonic() - t0
    err = (out / "stderr.txt").read_text(errors="replace")
    return CaseResult(clock, case, str(out), int(code), wall, err)


@contextlib.contextmanager
def _output_to(out: Path) -> Iterable[None]:
    """stdout and stderr of this process and its children into ``out``/stdout.txt, stderr.txt
    (the one-line messages of a side that lost its peer are checked there)."""
    import sys

    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    streams = (sys.stdout, sys.stderr)
    files = [open(out / "stdout.txt", "wb"), open(out / "stderr.txt", "wb")]  # noqa: SIM115
    try:
        for fd, f in zip((1, 2), files, strict=True):
            os.dup2(f.fileno(), fd)
        # this process's writes too, whatever sys.stdout/err were (a test runner's capture)
        sys.stdout = open(1, "w", closefd=False, buffering=1)  # noqa: SIM115
        sys.stderr = open(2, "w", closefd=False, buffering=1)  # noqa: SIM115
        yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        sys.stdout, sys.stderr = streams
        for fd, s in zip((1, 2), saved, strict=True):
            os.dup2(s, fd)
            os.close(s)
        for f in files:
            f.close()


def _worker(args: tuple[Setup, str, Case | None, str]) -> CaseResult:
    return _run_one(*args)


def _warm_models(setup: Setup) -> None:
    """Import and compile (numba) what a case runs, in this process."""
    from hil.rig import runner  # noqa: F401  (the imports a case needs)
    from hil.sim.offline import build_plant, build_vcu
    from vcu_sim.strategies import warm_up

    cfg = setup.config(next(iter(setup.cycles)))
    plant = build_plant(cfg)
    s0 = plant.initial_state(cfg.soc0)
    plant.step(s0, plant.sense(s0), None)
    warm_up(cfg.plant.motor.efficiency_map)
    build_vcu(cfg)


def _warm(setup: Setup, barrier: Any) -> None:
    """Pool initializer: the models compiled in this worker (at once when forked from a warm
    parent), then wait for the other workers, so that no real-time case runs beside another
    worker's compilation."""
    import threading

    _warm_models(setup)
    with contextlib.suppress(threading.BrokenBarrierError):
        barrier.wait(timeout=300)


def run_campaign(
    setup: Setup,
    cases: Sequence[Case],
    *,
    jobs: int | None = None,
    realtime_jobs: int | None = None,
    progress: Callable[[CaseResult], None] | None = None,
) -> tuple[dict[str, CaseResult], list[CaseResult]]:
    """Run the fault-free run of each clock and every case; returns (baselines by clock,
    results with measures and checks). Real-time runs first (``realtime_jobs`` at once), then
    lock-step (``jobs``, default: the cores). One at a time on a shared bus (``setup.bus``)."""
    cores = os.cpu_count() or 1
    jobs = max(1, jobs or cores)
    realtime_jobs = max(1, realtime_jobs or 3 * cores)
    shared_bus = setup.bus is not None and not setup.bus.startswith("virtual")
    if shared_bus or setup.processes:
        jobs = realtime_jobs = 1  # cases would see each other's frames
    clocks = [c for c in ("realtime", "lockstep") if any(x.clock == c for x in cases)]
    tags = itertools.count()
    runs: list[CaseResult] = []
    if max(jobs, realtime_jobs) > 1 and multiprocessing.get_start_method() == "fork":
        _warm_models(setup)  # compiled once here; the forked workers inherit it
    for clock in clocks:
        todo: list[Case | None] = [None, *(c for c in cases if c.clock == clock)]
        n = realtime_jobs if clock == "realtime" else jobs
        args = [(setup, clock, c, f"{os.getpid()}-{next(tags)}") for c in todo]
        if n == 1:
            for a in args:
                r = _worker(a)
                runs.append(r)
                if progress is not None:
                    progress(r)
            continue
        workers = min(n, len(args))
        barrier = multiprocessing.get_context().Barrier(workers)
        with ProcessPoolExecutor(max_workers=workers, initializer=_warm,
                                 initargs=(setup, barrier)) as pool:  # fmt: skip
            futs = [pool.submit(_worker, a) for a in args]
            for f in as_completed(futs):
                r = f.result()
                runs.append(r)
                if progress is not None:
                    progress(r)
    baselines = {r.clock: r for r in runs if r.case is None}
    cfg = load_config(setup.config_path, setup.overrides)
    results = []
    for r in runs:
        if r.case is None:
            continue
        evaluate(r, baselines.get(r.clock), cfg.e2e, cfg.dt_s)
        results.append(r)
    order = {c.id: i for i, c in enumerate(cases)}
    results.sort(key=lambda r: order[r.case.id])  # type: ignore[union-attr]
    for b in baselines.values():
        _measure_baseline(b)
    return baselines, results


# --------------------------------------------------------------------------------------------
# measuring and judging


def _read_run(run_dir: Path) -> tuple[pd.DataFrame | None, dict[str, Any], dict[str, Any]]:
    trace = None
    if (run_dir / "trace.parquet").is_file():
        trace = pd.read_parquet(run_dir / "trace.parquet")
    summary = json.loads((run_dir / "summary.json").read_text()) if (
        run_dir / "summary.json").is_file() else {}  # fmt: skip
    info = json.loads((run_dir / "run.json").read_text()) if (
        run_dir / "run.json").is_file() else {}  # fmt: skip
    return trace, summary, info


def _ids(names: Iterable[str]) -> set[int]:
    db = load_dbc()
    return {db.get_message_by_name(n).frame_id for n in names}


def _log_check(run_dir: Path) -> dict[str, Any]:
    """What bus.log holds: frames by side, problems, the last DYNO_Sync step, the last time a
    VCU frame was logged (against the log's first frame)."""
    from hil.logs.candump import read_frames
    from hil.logs.decode import decode_frames

    path = run_dir / "bus.log"
    if not path.is_file():
        return {"log": "missing"}
    try:
        fr = read_frames(path)
    except HilError as exc:
        return {"log": f"unreadable: {exc}"}
    ids = fr.can_id.astype(np.int64)
    plant_ids, vcu_ids = _ids((*PLANT_MESSAGES, SYNC)), _ids(VCU_MESSAGES)
    is_plant = np.isin(ids, list(plant_ids))
    is_vcu = np.isin(ids, list(vcu_ids))
    pr = fr.problems
    d: dict[str, Any] = {
        "log": "ok",
        "logged_plant": int(is_plant.sum()),
        "logged_vcu": int(is_vcu.sum()),
        "logged_other": int((~is_plant & ~is_vcu).sum()),
        "log_garbage_lines": int(pr.garbage_lines),
        "log_truncated_last_line": bool(pr.truncated_last_line),
    }
    dec = decode_frames(fr, load_dbc(), check_e2e=False)
    sync = dec.tables.get(SYNC)
    if sync is not None and len(sync):
        run = sync[sync["run_state"] == 0]
        steps = run["step_counter"].to_numpy(np.int64)
        d["log_last_step"] = int(steps.max()) if len(steps) else -1
        d["log_steps_missing"] = int(len(np.setdiff1d(np.arange(d["log_last_step"] + 1), steps)))
    return d


def _first(mask: np.ndarray, start: int = 0) -> int | None:
    idx = np.flatnonzero(mask[start:])
    return int(idx[0]) + start if idx.size else None


def _vcu_view(summary: dict[str, Any], messages: Sequence[str], t0: float,
              t1: float) -> dict[str, Any]:  # fmt: skip
    """At the VCU's receiver, from its E2E events of ``messages`` in [t0, t1]: the first
    non-OK status (detection), the first period the value was not usable (the safe state),
    when it was usable again, and the first valid frame after the detection."""
    ev = [e for e in summary.get("vcu_e2e_events", []) if e["message"] in messages
          and t0 - _EPS <= e["t_s"] <= t1 + _EPS]  # fmt: skip
    ev.sort(key=lambda e: e["t_s"])
    d: dict[str, Any] = {}
    det = next((e for e in ev if e["status"] not in _OK), None)
    if det is not None:
        d["t_detect_s"] = det["t_s"]
        d["detected_by"] = f"vcu rx {det['message']} {det['status']}"
        good = next((e for e in ev if e["t_s"] > det["t_s"] and e["status"] in _OK), None)
        if good is not None:
            d["t_valid_frame_s"] = good["t_s"]
    i_off = next((i for i, e in enumerate(ev) if not e["usable"]), None)
    if i_off is not None:
        d["t_unusable_s"] = ev[i_off]["t_s"]
        # usable again: every message of the view usable, after its first unusable period
        bad = set()
        for e in ev[i_off:]:
            (bad.discard if e["usable"] else bad.add)(e["message"])
            if not bad:
                d["t_usable_again_s"] = e["t_s"]
                break
    return d


def _plant_view(trace: pd.DataFrame, messages: Sequence[str], k0: int) -> dict[str, Any]:
    """Detection at the plant's receivers, from the e2e_status_<message> trace columns."""
    best: tuple[int, str, str] | None = None
    for m in messages:
        col = f"e2e_status_{m}"
        if col not in trace:
            continue
        st = trace[col].to_numpy()
        k = _first(~np.isin(st, [FrameStatus.OK, FrameStatus.OK_SOME_LOST]), k0)
        if k is not None and (best is None or k < best[0]):
            best = (k, m, FrameStatus(int(st[k])).name)
    if best is None:
        return {}
    return {"k_detect": best[0], "detected_by": f"plant rx {best[1]} {best[2]}"}


def _deviation(trace: pd.DataFrame | None, base: pd.DataFrame | None, dt: float) -> dict[str, Any]:
    if trace is None or base is None:
        return {}
    n = min(len(trace), len(base))
    if n == 0:
        return {}
    dv = np.abs(trace["speed_kmh"].to_numpy()[:n] - base["speed_kmh"].to_numpy()[:n])
    e = float(np.sum(trace["battery_power_kw"].to_numpy()[:n])) * dt / 3600.0
    eb = float(np.sum(base["battery_power_kw"].to_numpy()[:n])) * dt / 3600.0
    return {
        "max_speed_dev_kmh": float(dv.max()),
        "energy_change_wh": (e - eb) * 1e3,
        "energy_change_pct": 100.0 * (e - eb) / eb if eb else math.nan,
        "compared_steps": n,
    }


def _measure_baseline(r: CaseResult) -> None:
    trace, summary, info = _read_run(Path(r.run_dir))
    r.measures = {"steps": len(trace) if trace is not None else 0, **_log_check(Path(r.run_dir)),
                  "plant_frames_sent": summary.get("plant_frames_sent"),
                  "vcu_frames_sent": summary.get("vcu_frames_sent"),
                  "status": info.get("status")}  # fmt: skip
    for key in ("vcu_task_period_jitter_p99_us", "vcu_task_deadline_misses",
                "plant_frame_period_jitter_p99_us", "vcu_safe_state_steps",
                "plant_fallback_steps"):  # fmt: skip
        if key in summary:
            r.measures[key] = summary[key]
    r.checks = [("completed", r.exit_code == 0 and info.get("status") == "completed",
                 f"exit {r.exit_code}, run.json {info.get('status')}")]  # fmt: skip


def evaluate(r: CaseResult, base: CaseResult | None, p: E2EParams, dt: float) -> None:
    """Fill ``r.measures`` and ``r.checks`` (name, passed, detail) from its run folder against
    the fault-free run ``base`` of the same clock and the criterion of its fault kind.

    The reaction is what happened between the fault's start and its end plus the documented
    recovery time (and a few periods more): at the VCU, for a fault on one of its inputs, the
    usability of that message; at the plant, its fallback steps beyond the fault-free run's."""
    case = r.case
    assert case is not None
    crit = CRITERIA[case.criterion]
    run_dir = Path(r.run_dir)
    trace, summary, info = _read_run(run_dir)
    btrace = None if base is None else _read_run(Path(base.run_dir))[0]
    cycle_s = load_dbc().get_message_by_name(case.message or VCU_MESSAGES[0]).cycle_time / 1e3
    timeout_s = p.timeout_cycles * cycle_s
    realtime = case.clock == "realtime"
    slack = 1 if realtime else 0  # real time: a frame may land one period later
    k0 = round(case.start_s / dt)
    m: dict[str, Any] = {"when": _when(case), "exit_code": r.exit_code,
                         "vcu_exit": summary.get("vcu_exit"), "status": info.get("status"),
                         "reason": info.get("reason")}  # fmt: skip
    checks: list[tuple[str, bool, str]] = []
    end_s = case.end_s
    if case.criterion == "pause-vcu":
        resumed = [f["t_s"] for f in summary.get("process_faults", []) if f["action"] == "resume"]
        end_s = float(resumed[0]) if resumed and math.isfinite(resumed[0]) else end_s
    elif case.criterion == "restart-vcu" and trace is not None:
        # the fault ends with the new VCU's first frame (after the old one's last)
        st = np.column_stack([trace[f"e2e_status_{n}"].to_numpy() for n in VCU_MESSAGES])
        ok = np.isin(st, [FrameStatus.OK, FrameStatus.OK_SOME_LOST]).any(axis=1)
        k_gap = _first(~ok, k0)
        k_new = _first(ok, k_gap) if k_gap is not None else None
        if k_new is not None:
            end_s = k_new * dt
    m["end_s"] = end_s
    n_rec = crit.recover_periods(p)
    t_win = end_s + ((n_rec or 0) + slack + 3) * cycle_s if crit.reaction != "stopped" else math.inf
    k_win = math.inf if math.isinf(t_win) else round(t_win / dt)

    # what the receivers saw in the window ------------------------------------------------------
    tolerated = crit.reaction == "tolerated"
    vcu_msgs = ([case.message] if case.message in VCU_INPUT_MESSAGES and not tolerated
                else list(VCU_INPUT_MESSAGES))  # fmt: skip
    vview = _vcu_view(summary, vcu_msgs, case.start_s, t_win)
    plant_msgs = [case.message] if case.message in VCU_MESSAGES else list(VCU_MESSAGES)
    pview = _plant_view(trace, plant_msgs, k0) if trace is not None else {}
    if pview and pview["k_detect"] > k_win:
        pview = {}
    extra_fb = np.zeros(0, dtype=bool)
    if trace is not None:
        fb = trace["fallback"].to_numpy(bool)
        bfb = (btrace["fallback"].to_numpy(bool) if btrace is not None
               else np.zeros(len(fb), bool))  # fmt: skip
        n = min(len(fb), len(bfb)) if crit.reaction != "stopped" else len(fb)
        bfb = np.concatenate([bfb, np.zeros(max(0, n - len(bfb)), bool)])[:n]
        extra_fb = fb[:n] & ~bfb
        extra_fb[: min(k0, n)] = False
        if not math.isinf(k_win):
            extra_fb[int(k_win) + 1 :] = False

    # detection ----------------------------------------------------------------------------------
    if crit.detector == "vcu":
        view = vview
        t_det = view.get("t_detect_s")
    elif crit.detector == "plant":
        view = pview
        t_det = view["k_detect"] * dt if "k_detect" in view else None
    else:
        view, t_det = (vview if "t_detect_s" in vview else pview), None
    if "detected_by" in view:
        m["detected_by"] = view["detected_by"]
    if t_det is not None:
        m["detect_latency_ms"] = (t_det - case.start_s) * 1e3
    if case.criterion == "kill-plant" and not realtime:
        m["detected_by"] = "vcu peer timeout (no DYNO_Sync: the lock-step VCU has no period)"
    elif crit.detector != "none":
        bound = (timeout_s + cycle_s) * 1e3
        lat = m.get("detect_latency_ms")
        checks.append(("detected", lat is not None and -_EPS <= lat <= bound + _EPS,
                       f"{_fmt(lat)} ms by {m.get('detected_by', 'nobody')} (<= {bound:g} ms)"))  # fmt: skip

    # reaction -----------------------------------------------------------------------------------
    if "t_unusable_s" in vview:
        reaction = "safe state"
    elif extra_fb.any():
        reaction = "fallback"
    elif "t_detect_s" in vview or pview:
        reaction = "held"
    else:
        reaction = "tolerated"
    m.update(vcu_safe_state_steps=summary.get("vcu_safe_state_steps"),
             plant_fallback_steps=int(extra_fb.sum()))  # fmt: skip
    if crit.reaction == "stopped":
        reaction = f"{reaction}, then stopped" if reaction != "tolerated" else "stopped"
    m["reaction"] = reaction
    want = crit.reaction
    if want == "tolerated":
        ok = reaction in ("tolerated", "held")  # no safe state, no fallback
    elif want == "held/fallback":
        ok = reaction in ("held", "fallback")
    elif want == "stopped":
        first = {"kill-vcu": "fallback", "kill-plant": "safe state" if realtime else "stopped"}
        ok = reaction.startswith(first[case.criterion]) and reaction.endswith("stopped")
        want = f"{first[case.criterion]}, then stopped".replace("stopped, then ", "")
    else:
        ok = reaction == want
    checks.append(("reaction", ok, f"{reaction} (expected {want})"))

    # held periods before the reaction -------------------------------------------------------------
    if crit.hold and t_det is not None and reaction != "held":
        if crit.detector == "vcu":
            t_off = vview.get("t_unusable_s")
        else:
            k = _first(extra_fb, k0) if extra_fb.size else None
            t_off = None if k is None else k * dt
        held = None if t_off is None else round((t_off - t_det) / dt)
        m["held_periods"] = held
        checks.append(("held", held is not None and abs(held - p.hold_periods) <= slack,
                       f"{held} periods on the last value (expected {p.hold_periods})"))  # fmt: skip

    # recovery ---------------------------------------------------------------------------------------
    if n_rec is not None:
        if want == "safe state":
            t_back = vview.get("t_usable_again_s")
        elif want in ("fallback", "held/fallback"):
            k_end = round(end_s / dt)
            after = np.flatnonzero(~extra_fb[k_end:]) if extra_fb.size > k_end else np.zeros(0)
            t_back = (k_end + int(after[0])) * dt if after.size else None
        else:  # held: until the next valid frame
            t_back = vview.get("t_valid_frame_s")
        if t_back is not None:
            m["recover_ms"] = max(0.0, (t_back - end_s) * 1e3)
        bound = (n_rec + slack) * cycle_s * 1e3
        rec = m.get("recover_ms")
        checks.append(("recovered", rec is not None and rec <= bound + _EPS,
                       f"{_fmt(rec)} ms after {crit.end} (<= {bound:g} ms)"))  # fmt: skip

    # how the run ended ------------------------------------------------------------------------------
    side = {"kill-vcu": "plant:", "kill-plant": "vcu:"}.get(case.criterion)
    if side is not None:
        lines = [ln for ln in r.stderr.splitlines() if ln.startswith(side)]
        m["survivor_says"] = lines[-1] if lines else None
    if case.criterion == "kill-vcu":
        ok = (r.exit_code == 3 and info.get("status") == "interrupted"
              and "peer died" in str(info.get("reason")) and trace is not None
              and len(lines) == 1)  # fmt: skip
        checks.append(("ended", ok, f"plant exit {r.exit_code} ({len(lines)} line: "
                       f"{m['survivor_says']}), run.json {info.get('status')}: "
                       f"{info.get('reason')}"))  # fmt: skip
    elif case.criterion == "kill-plant":
        ok = (info.get("status") == "interrupted" and "kill" in str(info.get("reason"))
              and summary.get("vcu_exit") == 3 and len(lines) == 1)  # fmt: skip
        checks.append(("ended", ok, f"run.json {info.get('status')}: {info.get('reason')}; "
                       f"vcu exit {summary.get('vcu_exit')} ({len(lines)} line: "
                       f"{m['survivor_says']})"))  # fmt: skip
    else:
        ok = r.exit_code == 0 and summary.get("vcu_exit") == 0 and info.get("status") == "completed"
        checks.append(("completed", ok, f"exit {r.exit_code}, vcu exit {summary.get('vcu_exit')}, "
                       f"run.json {info.get('status')}"))  # fmt: skip

    # deviation against the fault-free run -------------------------------------------------------------
    m.update(_deviation(trace, btrace, dt))
    if crit.speed_bound_kmh is not None:
        dv = m.get("max_speed_dev_kmh")
        checks.append(("speed", dv is not None and dv <= crit.speed_bound_kmh + _EPS,
                       f"max deviation {_fmt(dv, 3)} km/h (<= {crit.speed_bound_kmh:g})"))  # fmt: skip

    # frames sent against frames logged ----------------------------------------------------------------
    log = _log_check(run_dir)
    m.update(log)
    sent_p, sent_v = summary.get("plant_frames_sent"), summary.get("vcu_frames_sent")
    sent_b = summary.get("plant_faults_bus_frames_sent", 0)
    m.update(plant_frames_sent=sent_p, vcu_frames_sent=sent_v, bus_fault_frames_sent=sent_b)
    if log.get("log") != "ok":
        checks.append(("log", False, str(log.get("log"))))
    else:
        pairs = [("plant", sent_p, log["logged_plant"])]
        # a killed plant's recorder misses what the VCU sends after; a restarted VCU's count
        # is the new one's only
        if case.criterion not in ("kill-plant", "restart-vcu"):
            pairs.append(("vcu", sent_v, log["logged_vcu"]))
        if sent_b:
            pairs.append(("bus faults", sent_b, log["logged_other"]))
        bad = [f"{s} sent {a} logged {b}" for s, a, b in pairs if a is not None and a != b]
        checks.append(("frames", not bad and log["log_garbage_lines"] == 0,
                       "; ".join(bad) or "every frame sent is in bus.log"))  # fmt: skip
        if crit.reaction == "stopped":
            k_kill = math.ceil(case.start_s / dt - _EPS)
            last = log.get("log_last_step", -1)
            ok = last >= k_kill - 1 and log.get("log_steps_missing", 1) == 0
            checks.append(("log readback", ok, f"steps 0..{last} all in bus.log "
                           f"(kill at step {k_kill}; {log.get('log_steps_missing')} missing)"))  # fmt: skip
    if case.criterion == "force":
        f = parse_fault(case.faults[0])
        vals = _logged_by_step(run_dir, f.message, f.signal, k0, round(f.end_s / dt))
        sig = load_dbc().get_message_by_name(f.message).get_signal_by_name(f.signal)
        want_v = f.param("value")
        ok = vals.size > 0 and bool(np.all(np.abs(vals - want_v) <= sig.scale / 2 + _EPS))
        checks.append(("on the wire", ok, f"{vals.size} frames of {f.message}.{f.signal} in "
                       f"the window, {np.unique(vals)[:3].tolist()} (forced {want_v:g})"))  # fmt: skip
    r.measures = m
    r.checks = checks


def _logged_by_step(run_dir: Path, message: str, signal: str, k0: int, k1: int) -> np.ndarray:
    """Values of ``message.signal`` in bus.log sent in steps k0..k1-1 (a plant frame belongs to
    the step of the DYNO_Sync that follows it)."""
    from hil.logs.candump import read_frames
    from hil.logs.decode import decode_frames

    dec = decode_frames(read_frames(run_dir / "bus.log"), load_dbc(), check_e2e=False)
    tab, sync = dec.tables.get(message), dec.tables.get(SYNC)
    if tab is None or sync is None or tab.empty:
        return np.zeros(0)
    left = tab[[signal]].reset_index().sort_values("t_s", kind="stable")
    right = sync[["step_counter"]].reset_index().sort_values("t_s", kind="stable")
    both = pd.merge_asof(left, right, on="t_s", direction="forward")
    sel = both["step_counter"].between(k0, k1 - 1)
    return both.loc[sel, signal].to_numpy(float)


def _when(case: Case) -> str:
    crit = CRITERIA[case.criterion]
    f = parse_fault(case.faults[0])
    if f.duration_s == 0:
        return f"{f.start_s:g} s" + (" (once)" if crit.key == "corrupt-once" else "")
    return f"{f.start_s:g}-{f.end_s:g} s"


def _fmt(v: Any, nd: int = 0) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{nd}f}"


# --------------------------------------------------------------------------------------------
# reports

COLUMNS = ("fault", "clock", "when", "detected by", "latency ms", "reaction", "recover ms",
           "max dv km/h", "energy change", "frames sent/logged", "verdict")  # fmt: skip


def _row(r: CaseResult) -> dict[str, str]:
    m, c = r.measures, r.case
    assert c is not None
    sent = [m.get("plant_frames_sent"), m.get("vcu_frames_sent")]
    logged = [m.get("logged_plant"), m.get("logged_vcu")]
    if m.get("bus_fault_frames_sent"):
        sent.append(m["bus_fault_frames_sent"])
        logged.append(m.get("logged_other"))
    frames = (
        " + ".join("?" if s is None else str(s) for s in sent)
        + " / "
        + " + ".join("?" if x is None else str(x) for x in logged)
    )
    e = m.get("energy_change_wh")
    energy = "-" if e is None else f"{e:+.1f} Wh ({m.get('energy_change_pct', math.nan):+.2f} %)"
    bad = [f"{n}: {d}" for n, ok, d in r.checks if not ok]
    return {
        "fault": c.name,
        "clock": c.clock,
        "when": m.get("when", ""),
        "detected by": m.get("detected_by", "-"),
        "latency ms": _fmt(m.get("detect_latency_ms")),
        "reaction": m.get("reaction", "-"),
        "recover ms": _fmt(m.get("recover_ms")),
        "max dv km/h": _fmt(m.get("max_speed_dev_kmh"), 2),
        "energy change": energy,
        "frames sent/logged": frames,
        "verdict": "PASS" if r.passed else "FAIL: " + "; ".join(bad),
    }


def markdown_table(results: Sequence[CaseResult]) -> str:
    """The verdict table as Markdown."""
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for r in results:
        row = _row(r)
        lines.append("| " + " | ".join(row[k].replace("|", "/") for k in COLUMNS) + " |")
    return "\n".join(lines)


def write_reports(out: Path, baselines: dict[str, CaseResult], results: Sequence[CaseResult],
                  p: E2EParams, header: str = "") -> dict[str, Path]:  # fmt: skip
    """verdicts.md, verdicts.json and junit.xml in ``out``; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    passed = sum(r.passed for r in results)
    base_lines = []
    for clock, b in sorted(baselines.items()):
        m = b.measures
        base_lines.append(
            f"- fault-free {clock}: {m.get('steps')} steps, {b.wall_s:.1f} s wall, frames sent "
            f"{m.get('plant_frames_sent')} + {m.get('vcu_frames_sent')} / logged "
            f"{m.get('logged_plant')} + {m.get('logged_vcu')}, "
            + ("ok" if b.passed else "FAIL: " + "; ".join(d for _, ok, d in b.checks if not ok))
        )
    md = [
        "# Fault campaign",
        "",
        header,
        "",
        *base_lines,
        "",
        f"**{passed} of {len(results)} cases pass.** Pass criteria: docs/faults.md; the numbers "
        f"of this run's [e2e]: hold_periods {p.hold_periods}, timeout_cycles "
        f"{p.timeout_cycles:g}, min_ok_state_invalid {p.min_ok_state_invalid}.",
        "",
        markdown_table(results),
        "",
    ]
    paths = {"md": out / "verdicts.md", "json": out / "verdicts.json", "junit": out / "junit.xml"}
    paths["md"].write_text("\n".join(md))
    doc = {
        "passed": passed,
        "cases": len(results),
        "e2e": asdict(p),
        "baselines": {k: {"run_dir": b.run_dir, "wall_s": b.wall_s, **b.measures,
                          "checks": b.checks} for k, b in baselines.items()},  # fmt: skip
        "results": [
            {"id": r.case.id, **asdict(r.case), "run_dir": r.run_dir, "wall_s": r.wall_s,  # type: ignore[union-attr,arg-type]
             "exit_code": r.exit_code, "measures": r.measures, "passed": r.passed,
             "checks": [{"check": n, "passed": ok, "detail": d} for n, ok, d in r.checks],
             "row": _row(r)}
            for r in results
        ],
    }  # fmt: skip
    write_json(paths["json"], doc)
    suite = ET.Element("testsuite", name="hil faults", tests=str(len(results)),
                       failures=str(len(results) - passed),
                       time=f"{sum(r.wall_s for r in results):.3f}")  # fmt: skip
    for r in results:
        c = r.case
        assert c is not None
        tc = ET.SubElement(suite, "testcase", classname=f"hil.faults.{c.clock}", name=c.name,
                           time=f"{r.wall_s:.3f}")  # fmt: skip
        bad = [f"{n}: {d}" for n, ok, d in r.checks if not ok]
        if bad:
            ET.SubElement(tc, "failure", message=bad[0]).text = "\n".join(bad)
        ET.SubElement(tc, "system-out").text = "\n".join(
            f"{'ok' if ok else 'FAIL'} {n}: {d}" for n, ok, d in r.checks
        )
    root = ET.Element("testsuites", name="hil faults", tests=suite.get("tests", "0"),
                      failures=suite.get("failures", "0"))  # fmt: skip
    root.append(suite)
    ET.ElementTree(root).write(paths["junit"], encoding="utf-8", xml_declaration=True)
    return paths
