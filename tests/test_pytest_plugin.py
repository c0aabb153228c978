"""The pytest plugin (entry point pytest11 ``hil``) used the way a team would: a test file of its
own, run by pytest in another folder, with the fixtures hil, hil_run, hil_bus and hil_plant."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from hil.testing.buses import udp_multicast_reason

pytest_plugins = ["pytester"]

ROOT = Path(__file__).resolve().parent.parent

USER_TESTS = """
import importlib.util
import sys
import threading

SCENARIO = {scenario!r}
EXAMPLE = {example!r}


def test_my_vcu(hil):
    r = hil.run_scenario(SCENARIO, vcu=f"{python} {{EXAMPLE}} --bus {{{{bus}}}}", segment_s=(0, 30))
    assert r.passed, r.report
    assert r.summary["steps"] == 300


def test_my_strict_case(hil_run):
    r = hil_run("strict.toml", vcu="builtin:even")
    assert r.passed, r.report


def test_my_vcu_in_this_process(hil_bus, hil_plant):
    spec = importlib.util.spec_from_file_location("foreign_vcu", EXAMPLE)
    fv = importlib.util.module_from_spec(spec)
    sys.modules["foreign_vcu"] = fv
    spec.loader.exec_module(fv)
    plant = hil_plant(SCENARIO, segment_s=(0, 30))
    bus = hil_bus.open()
    vcu = fv.ForeignVcu(bus, fv.load_dbc(fv.DEFAULT_DBC))
    t = threading.Thread(target=vcu.run, daemon=True)
    t.start()
    r = plant.result(timeout_s=300)
    t.join(timeout=30)
    bus.shutdown()
    assert r.passed, r.report
    assert vcu.steps == 300
"""

STRICT = """
cycle = "nedc"
segment_s = [0, 20]
strategy = "even"
criteria = ["plant_fallback_steps == 0", "max(speed_kmh) < 10"]
"""


def test_a_users_own_test_file_runs_scenarios_through_the_plugin(pytester, tmp_path):
    reason = udp_multicast_reason()
    if reason:
        pytest.skip(reason)
    pytester.makepyfile(
        test_my_vcu=USER_TESTS.format(
            scenario=str(ROOT / "scenarios" / "paper_even_noregen.toml"),
            example=str(ROOT / "examples" / "foreign_vcu.py"),
            python=sys.executable,
        )  # fmt: skip
    )
    (pytester.path / "strict.toml").write_text(STRICT)
    keep = tmp_path / "recordings"
    # a separate pytest process: the plugin comes in through its entry point, as for a user
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", f"--hil-out={keep}",
                                           timeout=600)  # fmt: skip
    result.assert_outcomes(passed=2, failed=1)
    result.stdout.fnmatch_lines([
        "*AssertionError: scenario strict: FAILED (builtin:even on virtual:hiltest-*",
        "*criterion `max(speed_kmh) < 10`: max(speed_kmh) = 15; expected max(speed_kmh) < 10",
        f"*recording: {keep}/test_my_vcu.py_test_my_strict_case/strict",
    ])  # fmt: skip
    folders = {p.parent.name: p.parent for p in keep.glob("*/*/verdict.json")}
    assert set(folders) == {"paper_even_noregen", "strict"}
    ran = keep / "test_my_vcu.py_test_my_vcu" / "paper_even_noregen"
    assert "foreign_vcu: 300 steps (0 safe state)" in (ran / "vcu.stdout").read_text()
    inproc = keep / "test_my_vcu.py_test_my_vcu_in_this_process" / "paper_even_noregen"
    assert (inproc / "trace.parquet").is_file() and not (inproc / "vcu.stdout").exists()
    assert (keep / "test_my_vcu.py_test_my_strict_case" / "strict" /
            "failed-2-max_speed_kmh_10.png").is_file()  # fmt: skip


def test_the_plugin_module_imports_nothing_heavy_when_pytest_loads_it():
    """Every pytest run in this environment loads it: no numba, pandas or python-can then."""
    import subprocess

    code = ("import sys; import hil.testing.plugin; "
            "print(sorted(m for m in ('numba', 'pandas', 'can', 'matplotlib', 'hil.rig') "
            "if m in sys.modules))")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "[]", out.stderr
