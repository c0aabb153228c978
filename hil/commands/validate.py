"""``hil validate``: simulate a cycle offline and compare it with measured dynamometer data.

The paper's case (section 4.2): ``hil validate --dyno FILE --cycle nedc --strategy even --no-regen
--soc0 0.9``. Writes ``REPORT-validation.md``, ``validation.json`` and ``validation.png`` (speed
and SOC overlays), and with ``--rerun`` logs the simulation and the dyno series into one recording
(``dyno/speed``, ``dyno/soc``, ...; the default blueprint overlays them on the simulated ones).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np
import pandas as pd

from hil.commands._common import add_config_arguments, config_from_args, run_dir, write_json
from hil.rerun.live import add_hil_rerun_arguments, resolve_save
from hil.validate.dyno import (
    DynoData,
    ValidationReport,
    load_dyno,
    load_map_file,
    parse_mapping,
    validate,
)

log = logging.getLogger(__name__)

#: Section 4.2 of the paper: the dynamometer validation case and its numbers.
PAPER_CASE = {"cycle": "nedc", "strategy": "even", "regen": False, "soc0": 0.9}
PAPER_NOTE = (
    "Paper, section 4.2 (NEDC, even split, no regeneration, SOC 90 % at the start): the SOC ends "
    "at 84.87 % in the paper's simulation and 84.8 % on the dynamometer; the simulated speed is "
    "within +-0.5 km/h of the measured one."
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "validate",
        help="compare an offline run with measured dynamometer data",
        description="Simulate a cycle offline and validate it against dynamometer data "
        "(CSV, XLSX or a CAN log): speed errors, drive-trace tolerance, end SOC, energy.",
    )
    p.add_argument(
        "--dyno",
        required=True,
        metavar="FILE",
        help="measured data: .csv/.xlsx (columns time, speed, soc, current, voltage) "
        "or a CAN log (.log/.asc/.blf/.mf4/.trc)",
    )
    p.add_argument(
        "--map",
        action="append",
        default=[],
        metavar="FIELD=COLUMN,...",
        help="file columns of the fields, e.g. time=Time[s],speed=Velocity,soc=SOC (repeatable)",
    )
    p.add_argument(
        "--units",
        action="append",
        default=[],
        metavar="FIELD=UNIT,...",
        help="units when the headers do not say: time s|ms|min, speed km/h|m/s|mph, "
        "soc fraction|percent",
    )
    p.add_argument(
        "--map-file", metavar="F.toml", help="TOML with [columns] and [units] tables (same keys)"
    )
    p.add_argument(
        "--apply-offset",
        action="store_true",
        help="shift the dyno data by the estimated time offset before comparing",
    )
    p.add_argument("--no-offset", action="store_true", help="do not estimate a time offset")
    p.add_argument("--out", metavar="DIR", help="output folder (default: recordings/<run-id>)")
    add_config_arguments(p, strategy_default="even")
    add_hil_rerun_arguments(p, default_save="<out>/run.rrd")
    p.set_defaults(func=run)


def _maps(args: argparse.Namespace) -> tuple[dict[str, str], dict[str, str]]:
    columns: dict[str, str] = {}
    units: dict[str, str] = {}
    if args.map_file:
        columns, units = load_map_file(args.map_file)
    for text in args.map:
        columns.update(parse_mapping(text, "--map"))
    for text in args.units:
        units.update(parse_mapping(text, "--units"))
    return columns, units


def is_paper_case(summary: dict, soc0: float) -> bool:
    """True for the paper's dynamometer case (NEDC, even, no regeneration, SOC0 0.9)."""
    return (
        str(summary.get("cycle", "")).startswith(PAPER_CASE["cycle"])
        and summary.get("strategy") == PAPER_CASE["strategy"]
        and summary.get("regen") is PAPER_CASE["regen"]
        and abs(soc0 - PAPER_CASE["soc0"]) < 1e-9
    )


def plot_validation(
    trace: pd.DataFrame, dyno: DynoData, report: ValidationReport, path: Path
) -> Path:
    """PNG with speed (desired, simulated, dyno) and SOC (simulated, dyno) over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_v, ax_s) = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True, layout="constrained")
    t = trace["time_s"].to_numpy()
    if "speed_desired_kmh" in trace:
        ax_v.plot(t, trace["speed_desired_kmh"], color="0.6", lw=2.2, label="desired")
    ax_v.plot(t, trace["speed_kmh"], color="tab:blue", lw=1.0, label="simulation")
    ax_v.plot(dyno.time_s, dyno.speed_kmh, color="tab:orange", lw=0.8, label="dyno")
    ax_v.set_ylabel("speed [km/h]")
    ax_v.set_title(
        f"speed RMSE dyno vs sim {report.speed_rmse_dyno_vs_sim_kmh:.2f} km/h, "
        f"max {report.speed_max_dyno_vs_sim_kmh:.2f} km/h",
        fontsize=10,
    )
    ax_v.legend(loc="upper left")
    ax_v.grid(alpha=0.3)
    ax_s.plot(t, 100 * trace["soc"], color="tab:blue", lw=1.2, label="simulation")
    if dyno.soc is not None:
        ax_s.step(dyno.time_s, 100 * dyno.soc, where="post", color="tab:orange", lw=1.0,
                  label="dyno")  # fmt: skip
    end = f"SOC at the end: sim {100 * report.soc_end_sim:.2f} %"
    if report.soc_end_dyno is not None:
        end += f", dyno {100 * report.soc_end_dyno:.2f} %"
    ax_s.set_title(end, fontsize=10)
    ax_s.set_ylabel("SOC [%]")
    ax_s.set_xlabel("time [s]")
    ax_s.legend(loc="upper right")
    ax_s.grid(alpha=0.3)
    for ax in (ax_v, ax_s):
        ax.axvspan(report.overlap_start_s, report.overlap_end_s, color="tab:green", alpha=0.04)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run(args: argparse.Namespace) -> int:
    columns, units = _maps(args)
    dyno = load_dyno(args.dyno, columns, units)  # before the simulation: fail fast
    cfg = config_from_args(args)

    from hil.sim.offline import simulate

    result = simulate(cfg)
    s = result.summary
    bat = cfg.plant.battery
    report = validate(
        result.trace,
        dyno,
        estimate_time_offset=not args.no_offset,
        apply_offset=args.apply_offset,
        capacity_ah=bat.capacity_ah,
        nominal_voltage_v=3.2 * bat.cells_in_series,  # LFP nominal cell voltage
    )
    out = (
        Path(args.out) if args.out else run_dir("recordings", "validate", s["cycle"], s["strategy"])
    )
    out.mkdir(parents=True, exist_ok=True)

    head = [
        f"Simulation: cycle {s['cycle']}, strategy {s['strategy']}, powertrain {s['powertrain']}, "
        f"regeneration {'on' if s['regen'] else 'off'}, SOC0 {cfg.soc0:g}, step {cfg.dt_s:g} s, "
        f"config `{cfg.source}`.",
    ]
    if is_paper_case(s, cfg.soc0):
        head.append(PAPER_NOTE)
    md = report.to_markdown()
    first, rest = md.split("\n", 1)
    md = "\n".join([first, "", *head, rest])
    (out / "REPORT-validation.md").write_text(md, encoding="utf-8")
    write_json(out / "validation.json", {**report.to_dict(), "simulation": s})
    png = plot_validation(result.trace, dyno, report, out / "validation.png")

    opts = resolve_save(args.rerun, out / "run.rrd")
    if opts.enabled:
        from hil.rerun.log import close_recording, log_trace, open_recording

        rec = open_recording("hil", args.rerun_recording_id, opts, batch=True)
        log_trace(rec, result.trace)
        log_trace(rec, dyno.to_frame())
        close_recording(rec)

    print(md)
    print(f"report: {out / 'REPORT-validation.md'}\nplot: {png}")
    if opts.save is not None:
        print(f"rerun recording: {opts.save}")
    if not np.isfinite(report.speed_rmse_dyno_vs_sim_kmh):
        log.warning("validate: the dyno speed has no finite value on the overlap")
    return 0
