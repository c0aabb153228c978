"""``hil sim`` end to end, and bad input: one line on stderr, exit 2, never a traceback."""

from __future__ import annotations

import json
import subprocess
import sys

import pandas as pd
import pytest

from hil.sim.offline import TRACE_COLUMNS


def hil(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hil.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
    )


def test_sim_writes_trace_and_summary(tmp_path) -> None:
    r = hil("sim", "--cycle", "nedc", "--strategy", "anlpso", "--seed", "3", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert "consumption" in r.stdout and "saving vs single-motor" in r.stdout
    tr = pd.read_parquet(tmp_path / "trace.parquet")
    assert list(tr.columns[: len(TRACE_COLUMNS)]) == list(TRACE_COLUMNS)
    assert len(tr) == 11790
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["seed"] == 3 and s["strategy"] == "anlpso"
    assert s["soc_end"] == pytest.approx(tr["soc"].iloc[-1])
    assert 10 < s["saving_vs_single_pct"] < 15


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--strategy", "magic"], "unknown strategy 'magic'"),
        (["--cycle", "ftp75"], "unknown cycle 'ftp75'"),
        (["--soc0", "1.5"], "soc_initial = 1.5: expected <= 1"),
        (["--soc0", "-0.1"], "soc_initial = -0.1: expected >= 0"),
        (["--set", "vehicle.mass_kg=-5"], "vehicle.mass_kg = -5: expected > 0"),
        (["--step", "0"], "step_s = 0: expected > 0"),
        (["--set", "motor.efficiency_map=/nonexistent.csv"], "/nonexistent.csv not found"),
        (["--set", "vehicle.wings=2"], "unknown config key 'vehicle.wings'"),
        (
            ["--set", "strategy.anlpso.seed_bounds=false"],
            "removed config key 'strategy.anlpso.seed_bounds': use strategy.name = \"anlpso_bounds\"",
        ),
        (["--config", "/nonexistent.toml"], "config file /nonexistent.toml not found"),
    ],
)
def test_bad_input_is_one_line(args: list[str], needle: str) -> None:
    r = hil("sim", "--no-compare", "--out", "/tmp/hil-never-written", *args)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], r.stderr


def test_a_vehicle_toml_with_the_removed_seed_bounds_key_is_one_line(tmp_path) -> None:
    """The range-end candidates are the strategy anlpso_bounds now, not a key of [strategy.anlpso]."""
    from hil.sim.data_io import DATA_DIR

    text = (DATA_DIR / "vehicles" / "paper_dual_ev.toml").read_text()
    old = tmp_path / "old.toml"
    section = "\n[strategy.anlpso]"
    old.write_text(text.replace(section, f"{section}\nseed_bounds = true", 1))
    r = hil("sim", "--no-compare", "--out", "/tmp/hil-never-written", "--config", str(old))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert lines == ["error: removed config key 'strategy.anlpso.seed_bounds': use strategy.name = "
                     "\"anlpso_bounds\" for the range-end candidates (\"anlpso\" is the paper's "
                     "algorithm)"]  # fmt: skip


def test_malformed_map_file(tmp_path) -> None:
    bad = tmp_path / "map.csv"
    bad.write_text("speed_rpm,0,10\n0,90,nan\n1000,90,90\n")
    r = hil("sim", "--no-compare", "--set", f"motor.efficiency_map={bad}")
    assert r.returncode == 2 and "not a finite number" in r.stderr and "Traceback" not in r.stderr
