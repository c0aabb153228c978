"""``hil sweep``: run a sweep spec (or a one-block grid from the command line) on an engine."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil.errors import HilError


def add_engine_arguments(p: argparse.ArgumentParser) -> None:
    """--engine, --workers and --scheduler (shared with ``hil calibrate``)."""
    g = p.add_argument_group("engine")
    g.add_argument("--engine", choices=("local", "dask"), default="local",
                   help="local: a process pool over every core (default); dask: a Dask cluster")  # fmt: skip
    g.add_argument("--workers", type=int, metavar="N",
                   help="local: worker processes (default: every core)")  # fmt: skip
    g.add_argument("--scheduler", "--address", dest="address", metavar="URL",
                   help="dask: the scheduler, e.g. tcp://10.0.0.5:8786 (default: a local cluster)")  # fmt: skip


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sweep", help="run many cases (grid, list, random) on every core or a cluster",
        description="Run a sweep: SPEC.toml (docs/sweeps.md), or a one-block grid from --set "
        "KEY=LO:HI:N / KEY=A,B and list-valued --cycle/--strategy/--powertrain. Resumable: "
        "run it again with the same --out to finish the missing cases.")  # fmt: skip
    p.add_argument("spec", nargs="?", metavar="SPEC.toml", help="sweep specification")
    g = p.add_argument_group("shorthand (without SPEC)")
    g.add_argument("--set", action="append", default=[], metavar="KEY=VALUES",
                   help="an axis (KEY=40:120:9 or KEY=a,b,c) or a fixed value (KEY=VALUE)")  # fmt: skip
    g.add_argument("--cycle", help="cycle(s), comma separated")
    g.add_argument("--strategy", help="strategy/Table 5 row(s), comma separated (also single)")
    g.add_argument("--powertrain", help="dual, single or dual,single")
    g.add_argument("--seeds", type=int, metavar="N", help="N replicates (case seeds differ)")
    g.add_argument("--sweep-seed", type=int, default=0, help="the seed case seeds derive from")
    g.add_argument("--name", help="sweep name (default: from the axes)")
    g.add_argument("--mode", choices=("offline", "hil"), default="offline",
                   help="offline (default) or lock-step HIL on the virtual bus")  # fmt: skip
    g.add_argument("--config", metavar="FILE", help="vehicle TOML")
    g.add_argument("--max-duration", type=float, metavar="S",
                   help="only the first S seconds of each cycle")  # fmt: skip
    p.add_argument("--out", metavar="DIR", help="output folder (default: recordings/sweeps/<name>)")
    p.add_argument("--fresh", action="store_true", help="discard what --out holds and start again")
    p.add_argument("--limit", type=int, metavar="N", help="run at most N missing cases this time")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_engine_arguments(p)
    p.set_defaults(func=run)


def spec_from_args(args: argparse.Namespace):
    """The sweep the arguments describe."""
    from hil.sweep.spec import load_spec, spec_from_cli

    shorthand = args.set or args.cycle or args.strategy or args.powertrain or args.seeds
    if args.spec:
        if shorthand:
            raise HilError("hil sweep: give a SPEC file or shorthand axes (--set ...), not both")
        return load_spec(args.spec)
    return spec_from_cli(args.set, cycles=args.cycle, strategies=args.strategy,
                         powertrains=args.powertrain, seeds=args.seeds, name=args.name,
                         sweep_seed=args.sweep_seed, mode=args.mode, config=args.config,
                         max_duration_s=args.max_duration)  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from hil.sweep.engines import make_engine
    from hil.sweep.report import write_report
    from hil.sweep.run import run_sweep
    from hil.sweep.spec import expand

    spec = spec_from_args(args)
    out = Path(args.out) if args.out else Path("recordings") / "sweeps" / spec.name
    res = run_sweep(spec, out,
                    lambda: make_engine(args.engine, workers=args.workers, address=args.address),
                    progress=not args.quiet and sys.stderr.isatty(), fresh=args.fresh,
                    limit=args.limit)  # fmt: skip
    cases = expand(spec)
    info: dict[str, object] = {"cases run now": res.n_run, "found done": res.n_skipped}
    if res.n_run:
        info.update(engine=res.engine, workers=res.workers)
        info["cases/s"] = f"{res.n_run / res.elapsed_s:.2f}" if res.elapsed_s else "-"
    report, _ = write_report(res.table, spec, cases, out, run_info=info)
    extra = ""
    if spec.report.get("kind") == "offset-budget":
        from hil.validate.offset_budget import write_offset_report

        extra = f"\n  offset budget: {write_offset_report(res.table, out)}"
    missing = res.n_cases - len(res.table)
    how = (f" ({res.engine}, {res.workers} workers, {res.elapsed_s:.1f} s + {res.warm_s:.1f} s "
           "warm-up)" if res.n_run else "")  # fmt: skip
    print(f"hil sweep {spec.name}: {res.n_run} run, {res.n_skipped} already done, "
          f"{missing} missing, of {res.n_cases} cases{how}")  # fmt: skip
    print(f"  table: {out / 'results.parquet'}\n  report: {report}{extra}")
    return 0 if missing == 0 or args.limit else 1
