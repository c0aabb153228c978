"""Make ``recordings/samples/``: short committed HIL runs, one per strategy, for tests and docs.

Each sample is ``hil run --threads --bus virtual:samples`` (lock-step, candump ``.log``) of the
first 30 s of NEDC (``recordings/samples/nedc30.csv``: standstill, the first ECE-15 hill to
15 km/h and its braking back to standstill), written to ``recordings/samples/<name>/``:
``bus.log``, ``run.json``, ``summary.json`` and ``trace.parquet``. The runs are made from the
repository root with relative paths, so ``run.json`` names the cycle as
``recordings/samples/nedc30.csv``. Each sample folder stays below ``MAX_SAMPLE_BYTES``.

The frames are deterministic (lock-step); only timestamps, run.json times and the measured
compute times change from one generation to the next.

Usage: ``python bench/make_samples.py [--only NAME ...]``
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = Path("recordings") / "samples"  # relative to ROOT
CYCLE = SAMPLES / "nedc30.csv"
CYCLE_S = 30.0
MAX_SAMPLE_BYTES = 300_000
#: name -> extra ``hil run`` options (the strategy always given, the seed where it matters)
RUNS: dict[str, list[str]] = {
    "nedc30-even": ["--strategy", "even"],
    "nedc30-rule": ["--strategy", "rule"],
    "nedc30-anlpso": ["--strategy", "anlpso", "--seed", "7"],
    "nedc30-table": ["--strategy", "table"],
    "nedc30-single": ["--strategy", "even", "--powertrain", "single"],
}
FILES = ("bus.log", "run.json", "summary.json", "trace.parquet")


def write_cycle() -> Path:
    """The first ``CYCLE_S`` seconds of the bundled NEDC as a user cycle CSV."""
    from hil.sim.data_io import DATA_DIR

    nedc = pd.read_csv(DATA_DIR / "cycles" / "nedc.csv")
    part = nedc[nedc["time_s"] <= CYCLE_S]
    out = ROOT / CYCLE
    out.parent.mkdir(parents=True, exist_ok=True)
    part.to_csv(out, index=False, lineterminator="\n")
    return out


def make(name: str, options: list[str]) -> int:
    """Run one sample; returns the folder's size in bytes."""
    out = SAMPLES / name
    if (ROOT / out).exists():
        shutil.rmtree(ROOT / out)
    cmd = [sys.executable, "-m", "hil.cli", "run", "--threads", "--bus", "virtual:samples",
           "--cycle", str(CYCLE), *options, "--out", str(out)]  # fmt: skip
    env = {**os.environ, "NUMBA_CPU_NAME": os.environ.get("NUMBA_CPU_NAME", "generic")}
    subprocess.run(cmd, cwd=ROOT, env=env, check=True, stdout=subprocess.DEVNULL)
    extra = sorted(p.name for p in (ROOT / out).iterdir() if p.name not in FILES)
    for p in extra:  # e.g. rerun files: not part of a sample
        path = ROOT / out / p
        shutil.rmtree(path) if path.is_dir() else path.unlink()
    size = sum((ROOT / out / f).stat().st_size for f in FILES)
    if size > MAX_SAMPLE_BYTES:
        raise SystemExit(f"{out}: {size} bytes, more than {MAX_SAMPLE_BYTES}: shorten CYCLE_S")
    return size


def main(argv: list[str] | None = None) -> int:
    """Write the cycle and every (or the chosen) sample; print their sizes."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", choices=sorted(RUNS), help="only these samples")
    args = ap.parse_args(argv)
    print(f"cycle: {write_cycle().relative_to(ROOT)}")
    for name in args.only or RUNS:
        size = make(name, RUNS[name])
        sizes = ", ".join(
            f"{f} {(ROOT / SAMPLES / name / f).stat().st_size / 1e3:.0f} kB" for f in FILES
        )
        print(f"{SAMPLES / name}: {size / 1e3:.0f} kB ({sizes})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
