"""Running HIL: each side alone on a bus, both as two OS processes, or both as threads on
python-can's in-process ``virtual`` bus (the fallback where the kernel has no SocketCAN)."""

from __future__ import annotations

import contextlib
import json
import logging
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can
import pandas as pd

from hil.can.bus import BusSpec, open_bus, parse_bus_spec, socketcan_available
from hil.errors import HilError
from hil.logs.recording import Recorder, RunInfo, interrupt_reason
from hil.logs.rundir import write_json
from hil.rig.nodes import PeerLost, PlantNode, Stopped, VcuNode
from hil.sim.config import RunConfig

if TYPE_CHECKING:
    from hil.rerun.live import HilRerun

log = logging.getLogger(__name__)

EXIT_OK, EXIT_FAULT, EXIT_PEER_LOST, EXIT_INTERRUPTED = 0, 1, 3, 130


class StopOnSignal:
    """SIGINT/SIGTERM set a stop event (the loops then stop cleanly) and remember the reason."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.reason: str | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> StopOnSignal:
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self._previous[s] = signal.signal(s, self._handle)
        return self

    def _handle(self, signum: int, frame: object) -> None:
        self.reason = signal.Signals(signum).name
        self.event.set()

    def __exit__(self, *exc: object) -> None:
        for s, h in self._previous.items():
            signal.signal(s, h)


def resolve_bus(spec: str | None) -> tuple[BusSpec, str | None]:
    """The bus to use and a notice when falling back to the virtual bus.

    No spec: socketcan vcan0 where the kernel offers it, else ``virtual:hil`` with a notice."""
    if spec:
        return parse_bus_spec(spec), None
    if socketcan_available("vcan0"):
        return parse_bus_spec("socketcan:vcan0"), None
    return parse_bus_spec("virtual:hil"), (
        "notice: no SocketCAN vcan0 on this machine; using python-can's virtual bus "
        "(plant and VCU as threads in one process)"
    )


def _run_info(cfg: RunConfig, out: Path, clock: str, bus: BusSpec, rec: Recorder | None) -> RunInfo:
    return RunInfo(
        out,
        cycle=cfg.cycle_name,
        strategy=cfg.strategy.name,
        seed=cfg.strategy.seed,
        powertrain=cfg.plant.powertrain,
        options={
            "clock": clock,
            "bus": f"{bus.interface}:{bus.channel}",
            "config": cfg.source,
            "regen": cfg.vcu.regen_enabled,
            "soc0": cfg.soc0,
            "step_s": cfg.dt_s,
            "overrides": cfg.overrides,  # every --set, --cap, ... applied to the TOML
        },  # fmt: skip
        bus_log=rec.path.name if rec else None,
    )


def save_plant_result(out: Path, trace: pd.DataFrame, summary: dict[str, Any]) -> None:
    """trace.parquet and summary.json of a plant run."""
    out.mkdir(parents=True, exist_ok=True)
    trace.to_parquet(out / "trace.parquet", index=False)
    write_json(out / "summary.json", summary)


def run_plant(cfg: RunConfig, bus_spec: BusSpec, clock: str, out: Path, *, record: str | None = None,
              stop: threading.Event | None = None, rerun: HilRerun | None = None,
              **kw: Any) -> tuple[int, dict[str, Any]]:  # fmt: skip
    """The plant side alone on a bus; writes the trace and summary; returns (exit code, summary).
    With ``rerun``, its steps are logged live (costs in the summary, ``rerun_plant_*``)."""
    from hil.rerun.live import attach

    code, summary = EXIT_OK, {}
    bus = open_bus(bus_spec, receive_own_messages=False)
    try:
        with _side_recording(cfg, bus_spec, clock, out, record) as info:
            node = PlantNode(cfg, bus, clock=clock, stop=stop, on_sent=None, **kw)
            live = attach(node, rerun)
            try:
                trace, summary = node.run()
                if live is not None:
                    summary.update(live.close())
                save_plant_result(out, trace, summary)
                info.status, info.summary = "completed", summary
            except PeerLost as exc:
                code, info.status, info.reason = EXIT_PEER_LOST, "interrupted", f"peer died: {exc}"
                print(f"plant: {exc}; stopping at step {node.k}", file=sys.stderr)
            except Stopped:
                code, info.status, info.reason = EXIT_INTERRUPTED, "interrupted", "stopped"
                print(f"plant: stopped at step {node.k}", file=sys.stderr)
            finally:
                if live is not None:
                    live.close()
    finally:
        bus.shutdown()
    return code, summary


@contextlib.contextmanager
def _side_recording(cfg: RunConfig, bus_spec: BusSpec, clock: str, out: Path | None,
                    record: str | None, *, run_json: bool = True) -> Iterator[RunInfo]:  # fmt: skip
    """One side's run.json and, with ``record`` (a log format), every frame on the bus into
    ``out``. run.json says ``running`` first; the caller sets how the side ended, an exception
    that escapes marks it interrupted; it is written after the log is flushed and closed.
    ``run_json=False`` writes none unless recording (the VCU side)."""
    recorder = Recorder(out, record) if record else None
    write = run_json or recorder is not None
    info = _run_info(cfg, out if write else Path(), clock, bus_spec, recorder)  # kept in memory
    if write:
        info.status = "running"
        info.write()
    notifier = _record_all(bus_spec, recorder) if recorder is not None else None
    try:
        yield info
    except BaseException as exc:
        if info.status == "running":
            info.status, info.reason = "interrupted", interrupt_reason(exc)
        raise
    finally:
        if notifier is not None:
            notifier.stop()
        if recorder is not None:
            recorder.stop()
        if write:
            info.write()


def _record_all(bus_spec: BusSpec, recorder: Recorder) -> can.Notifier:
    """A separate bus that sees every frame (both sides') feeding the recorder."""
    rbus = open_bus(bus_spec, receive_own_messages=True)
    notifier = can.Notifier(rbus, [recorder], timeout=0.1)
    orig_stop = notifier.stop

    def stop(timeout: float = 5.0) -> None:
        orig_stop(timeout)
        rbus.shutdown()

    notifier.stop = stop  # type: ignore[method-assign]
    return notifier


def run_vcu(cfg: RunConfig, bus_spec: BusSpec, clock: str, *, stop: threading.Event | None = None,
            rerun: HilRerun | None = None, out: Path | None = None, record: str | None = None,
            **kw: Any) -> tuple[int, dict[str, Any]]:  # fmt: skip
    """The VCU side alone on a bus until the plant says the run is over. With ``rerun``, its
    steps are logged live (costs in the report, ``rerun_vcu_*``). With ``record`` (a log format)
    every frame on the bus goes to ``out`` with a run.json, as the plant side records."""
    from hil.rerun.live import attach

    if record and out is None:
        raise HilError("hil vcu --record: needs an output folder (--out)")
    code, rep = EXIT_OK, {}
    bus = open_bus(bus_spec)
    try:
        with _side_recording(cfg, bus_spec, clock, out, record, run_json=False) as info:
            node = VcuNode(cfg, bus, clock=clock, stop=stop, **kw)
            live = attach(node, rerun)
            try:
                rep = node.run()
                if live is not None:
                    rep = {**rep, **live.close()}
                info.status, info.summary = "completed", rep
            except PeerLost as exc:
                print(f"vcu: {exc}; commanding zero torque and stopping", file=sys.stderr)
                code, rep = EXIT_PEER_LOST, node.report(0.0)
                info.status, info.reason, info.summary = "interrupted", f"peer died: {exc}", rep
            except Stopped:
                print(f"vcu: stopped after {node.steps} steps", file=sys.stderr)
                code, rep = EXIT_INTERRUPTED, node.report(0.0)
                info.status, info.reason, info.summary = "interrupted", "stopped", rep
            finally:
                if live is not None:
                    live.close()
    finally:
        bus.shutdown()
    return code, rep


def run_threads(cfg: RunConfig, bus_spec: BusSpec, clock: str, out: Path, *, record: str | None = "log",
                stop: threading.Event | None = None,
                rerun: HilRerun | None = None) -> tuple[int, dict[str, Any]]:  # fmt: skip
    """Both sides as threads of this process (python-can ``virtual`` bus)."""
    stop = stop or threading.Event()
    vcu_result: dict[str, Any] = {}

    def vcu_thread() -> None:
        code, rep = run_vcu(cfg, bus_spec, clock, stop=stop, rerun=rerun)
        vcu_result.update(rep, vcu_exit=code)

    t = threading.Thread(target=vcu_thread, name="vcu", daemon=True)
    t.start()
    code, summary = run_plant(cfg, bus_spec, clock, out, record=record, stop=stop, rerun=rerun)
    if code != EXIT_OK:
        stop.set()
    t.join(timeout=10)
    summary.update(vcu_result)
    if summary:
        write_json(out / "summary.json", summary)
    return code, summary


def run_processes(argv_common: list[str], bus_spec: BusSpec, clock: str, out: Path, *,
                  record: str | None, stop: threading.Event,
                  rerun: HilRerun | None = None) -> tuple[int, dict[str, Any]]:  # fmt: skip
    """Plant and VCU as two OS processes (``hil plant`` / ``hil vcu``); waits for both.

    If one side exits with a fault, the other notices through its own timeout; if the user
    interrupts, both get SIGTERM."""
    bus = f"{bus_spec.interface}:{bus_spec.channel}"
    base = [sys.executable, "-m", "hil.cli"]
    vcu_out = out / "vcu.json"
    rr_argv = {s: rerun.child_argv(s) if rerun is not None else [] for s in ("plant", "vcu")}
    vcu = subprocess.Popen([*base, "vcu", "--bus", bus, "--clock", clock, "--report", str(vcu_out),
                            *argv_common, *rr_argv["vcu"]])  # fmt: skip
    plant_cmd = [*base, "plant", "--bus", bus, "--clock", clock, "--out", str(out), *argv_common,
                 *rr_argv["plant"]]  # fmt: skip
    if record:
        plant_cmd += ["--record", record]
    plant = subprocess.Popen(plant_cmd)
    procs = {"plant": plant, "vcu": vcu}
    try:
        while any(p.poll() is None for p in procs.values()):
            if stop.is_set():
                for p in procs.values():
                    if p.poll() is None:
                        p.send_signal(signal.SIGTERM)
                for p in procs.values():
                    p.wait(timeout=15)
                break
            time.sleep(0.05)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    codes = {n: p.returncode for n, p in procs.items()}
    summary: dict[str, Any] = {}
    if (out / "summary.json").is_file():
        summary = json.loads((out / "summary.json").read_text())
    if vcu_out.is_file():
        summary.update(json.loads(vcu_out.read_text()))
    summary.update(plant_exit=codes["plant"], vcu_exit=codes["vcu"])
    if summary:
        write_json(out / "summary.json", summary)
    code = codes["plant"] or codes["vcu"]
    if stop.is_set() and code == 0:
        code = EXIT_INTERRUPTED
    return code, summary


def check_bus_usable(spec: BusSpec) -> None:
    """A clear error before starting processes on a socketcan interface that is not there."""
    if spec.interface == "socketcan" and not socketcan_available(spec.channel):
        raise HilError(
            f"socketcan interface {spec.channel} is not available on this machine "
            "(create it with `hil vcan up`, needs root and a kernel with vcan; or use virtual:<name>)"
        )
