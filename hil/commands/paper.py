"""``hil paper``: reproduce the paper's tables and figures into REPORT.md and PNGs."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from hil.commands._common import add_config_arguments, config_from_args


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("paper", help="reproduce Table 5, Figure 17, Table 4, the validation case",
                       description="Reproduce the paper's results into DIR/REPORT.md and PNG plots.")  # fmt: skip
    add_config_arguments(p)
    p.add_argument("--out", metavar="DIR", default="report", help="output folder (default: report)")
    p.add_argument("--seeds", type=int, default=200, help="seeds for the Figure 17 study")
    p.add_argument("--no-calibration", action="store_true", help="skip the T_switch calibration")
    p.add_argument("--sweeps", metavar="DIR", default="sweeps",
                   help="sweep specs to list as the report's studies (default: sweeps)")  # fmt: skip
    p.add_argument("--studies", metavar="DIR", default="recordings/sweeps",
                   help="where their results are, linked when present (default: recordings/sweeps)")  # fmt: skip
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.validate.paper import reproduce
    from hil.validate.report import write_report

    cfg = config_from_args(args)
    t0 = time.perf_counter()
    res = reproduce(cfg, seeds=args.seeds, calibrate=not args.no_calibration,
                    log=lambda m: print(m, file=sys.stderr))  # fmt: skip
    path = write_report(res, Path(args.out), Path(args.sweeps), Path(args.studies))
    t5 = res.table5
    print("Table 5 (ours | paper), kWh/100 km:")
    for r in t5.itertuples():
        paper = (
            ""
            if r.paper_consumption_kwh_per_100km is None
            else f" | {r.paper_consumption_kwh_per_100km:.2f}"
        )
        print(f"  {r.cycle:5} {r.row:13} {r.consumption_kwh_per_100km:6.2f}{paper}")
    print(
        f"validation: SOC end {res.validation['soc_end'] * 100:.2f} % (paper 84.87 % sim, 84.8 % dyno)"
    )
    print(f"report: {path} ({time.perf_counter() - t0:.0f} s)")
    return 0
