"""One test per fault kind on both clocks (issue 11): each fault is detected within its
message's timeout plus one period, gets the documented reaction, the run recovers within the
documented number of periods after the fault ends, and nothing crashes. Kills with real OS
processes leave a log that reads back completely up to the last period before the kill, a
run.json that says interrupted and why, and a survivor that exits non-zero with one line. A
vcan-marked test runs a subset of ``hil faults`` over vcan0 with the VCU as its own process.

The cases run through hil.rig.campaign (the same runs ``hil faults`` makes), on a 10 s segment
of NEDC (10-20 s, the car starts at 11 s), the fault 2 s in; the real-time ones in parallel."""

from __future__ import annotations

import json
import random
import threading
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hil.can.bus import parse_bus_spec
from hil.can.codec import load_dbc
from hil.can.faults import FAULT_KINDS, parse_fault
from hil.logs.candump import read_frames
from hil.logs.decode import decode_frames
from hil.rig.campaign import (
    CRITERIA,
    CaseResult,
    Setup,
    criteria_markdown,
    extra_cases,
    run_campaign,
    select_cases,
    standard_cases,
    write_reports,
)
from hil.rig.nodes import PLANT_MESSAGES, SYNC
from hil.rig.runner import run_processes
from hil.sim.config import load_config

ROOT = Path(__file__).resolve().parents[1]
AT_S = 2.0  # fault start, s into the segment (NEDC 12 s: accelerating)
SEGMENT = (10.0, 20.0)
PEER_TIMEOUT_S = 3.0
#: fault kind of the format -> the campaign case that tests it
KINDS = {
    "drop": "drop:MCU1_Status",
    "delay": "delay:BMS_Status",
    "repeat": "repeat:DYNO_Driver",
    "freeze-counter": "freeze-counter:MCU2_Limits",
    "skip-counter": "skip-counter:BMS_Status",
    "corrupt-crc": "corrupt:VCU_TorqueCmd",
    "corrupt-crc once": "corrupt-once:MCU1_Limits",
    "wrong-length": "wrong-length:MCU1_Status",
    "force": "force:BMS_Status.soc",
    "out-of-range": "out-of-range:BMS_Status.soc",
    "out-of-range undetectable": "out-of-range:MCU2_Status.em2_speed_rpm",
    "unknown-id": "unknown-id",
    "flood": "flood",
    "kill vcu": "kill:vcu",
    "kill plant": "kill:plant",
    "pause": "pause:vcu",
    "restart": "restart:vcu",
}
#: lock-step is exact: (detection latency ms, recovery ms after the fault's end); the E2E state
#: machine with [e2e] of the TOML: the first faulted period is seen at once (a frozen counter
#: one period later: its first frame is still a valid one), the consumer uses the message
#: again in the min_ok_state_invalid-th good period (200 ms), a skipped counter needs one
#: resync frame more (a delay is left out: its delayed and fresh frames interleave at its end)
LOCKSTEP_EXACT = {
    "drop": (0, 200),
    "repeat": (0, 200),
    "freeze-counter": (100, 200),
    "skip-counter": (0, 300),
    "corrupt-crc": (0, 200),
    "corrupt-crc once": (0, 0),
    "wrong-length": (0, 200),
    "out-of-range": (0, 200),
}
CFG = load_config(overrides={"cycle.name": "nedc"})
P = CFG.e2e
PERIOD_MS = 100.0
_results: dict[str, dict[str, CaseResult]] = {}


def _segment_csv(path: Path, start: float, end: float) -> str:
    c = CFG.cycle()
    t = np.concatenate(([start], c.time_s[(c.time_s > start) & (c.time_s < end)], [end]))
    pd.DataFrame({"time_s": t - start, "speed_kmh": np.interp(t, c.time_s, c.speed_kmh)}).to_csv(
        path, index=False
    )
    return str(path)


def _campaign(clock: str, tmp: Path) -> dict[str, CaseResult]:
    if clock not in _results:
        cycle = _segment_csv(tmp / "segment.csv", *SEGMENT)
        cases = standard_cases(AT_S, P, (clock,)) + extra_cases(AT_S, (clock,))
        cases = select_cases(cases, list(KINDS.values()))
        setup = Setup(config_path=CFG.source, overrides=dict(CFG.overrides),
                      cycles={clock: cycle}, out=str(tmp), peer_timeout_s=PEER_TIMEOUT_S)  # fmt: skip
        base, results = run_campaign(setup, cases, jobs=2, realtime_jobs=6)
        _results[clock] = {r.case.name: r for r in results}  # type: ignore[union-attr]
        _results[clock]["(fault-free)"] = base[clock]
    return _results[clock]


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    return lambda clock: _campaign(clock, tmp_path_factory.mktemp(f"faults-{clock}"))


CLOCK_PARAMS = [pytest.param("lockstep"), pytest.param("realtime", marks=pytest.mark.slow)]


@pytest.mark.parametrize("clock", CLOCK_PARAMS)
@pytest.mark.parametrize("kind", list(KINDS))
def test_fault_kind(kind: str, clock: str, campaign) -> None:
    res = campaign(clock)
    r = res[KINDS[kind]]
    base = res["(fault-free)"]
    assert base.passed, base.checks
    m, crit = r.measures, CRITERIA[r.case.criterion]
    slack = 1 if clock == "realtime" else 0
    # detected within the message's timeout plus one period
    if crit.detector != "none" and not (kind == "kill plant" and clock == "lockstep"):
        lat = m["detect_latency_ms"]
        assert 0 <= lat <= P.timeout_cycles * PERIOD_MS + PERIOD_MS, m
        assert m["detected_by"].startswith(f"{crit.detector} rx "), m
    # the documented reaction
    want = {"kill vcu": "fallback, then stopped", "restart": None,
            "kill plant": "safe state, then stopped" if clock == "realtime" else "stopped",
            "force": "tolerated", "unknown-id": "tolerated",
            "out-of-range undetectable": "tolerated"}.get(kind, crit.reaction)  # fmt: skip
    if kind == "flood":
        assert m["reaction"] in ("tolerated", "held"), m  # no safe state, no fallback
    elif kind == "restart":
        assert m["reaction"] in ("held", "fallback"), m
    else:
        assert m["reaction"] == want, m
    if crit.hold and m["reaction"] not in ("held", "tolerated"):
        assert abs(m["held_periods"] - P.hold_periods) <= slack, m
    # recovered within the documented periods after the fault's end
    n = crit.recover_periods(P)
    if n is not None:
        assert m["recover_ms"] <= (n + slack) * PERIOD_MS + 1e-6, m
    if clock == "lockstep" and kind in LOCKSTEP_EXACT:
        lat, rec = LOCKSTEP_EXACT[kind]
        assert round(m["detect_latency_ms"]) == lat and round(m["recover_ms"]) == rec, m
    # no crash: the sides ended as they should, no traceback
    assert "Traceback" not in r.stderr, r.stderr
    if kind == "kill vcu":
        assert r.exit_code == 3 and m["status"] == "interrupted", m
        assert m["reason"].startswith("peer died: VCU silent"), m
        assert m["survivor_says"].startswith("plant: VCU silent"), m
    elif kind == "kill plant":
        assert m["status"] == "interrupted" and "killed" in m["reason"], m
        assert m["vcu_exit"] == 3 and m["survivor_says"].startswith("vcu: plant silent"), m
    else:
        assert r.exit_code == 0 and m["vcu_exit"] == 0 and m["status"] == "completed", m
    # every frame a side sent is in the log; and the campaign's own verdict
    assert m["log_garbage_lines"] == 0
    if kind not in ("kill plant", "restart"):
        assert m["vcu_frames_sent"] in (None, m["logged_vcu"]), m
    if kind != "kill plant":
        assert m["plant_frames_sent"] == m["logged_plant"], m
    assert r.passed, [c for c in r.checks if not c[1]]


def test_specific_numbers_of_the_kinds(campaign) -> None:
    """What only some kinds show: the flood's and unknown-id's frames are on the bus and
    counted by the VCU as unknown; the forced SOC reaches the VCU; a lost VCU_Demand costs no
    fallback; the VCU's pause shows as one late period."""
    res = campaign("lockstep")
    flood, unknown = res["flood"].measures, res["unknown-id"].measures
    assert flood["bus_fault_frames_sent"] == flood["logged_other"] > 0
    assert unknown["bus_fault_frames_sent"] == unknown["logged_other"] > 0
    summary = json.loads((Path(res["unknown-id"].run_dir) / "summary.json").read_text())
    assert f"unknown id {unknown['logged_other']}" in summary["vcu_rx"]
    forced = [c for c in res["force:BMS_Status.soc"].checks if c[0] == "on the wire"]
    assert forced and forced[0][1] and "[0.05]" in forced[0][2]
    drop = res["drop:MCU1_Status"].measures
    # 1 s lost: hold_periods on the last value, then safe state to the end of the window and
    # min_ok_state_invalid - 1 periods after it; the plant brakes by fallback meanwhile
    assert drop["plant_fallback_steps"] == 10 - P.hold_periods + P.min_ok_state_invalid - 1


def test_reports_are_markdown_json_and_junit(campaign, tmp_path) -> None:
    res = campaign("lockstep")
    results = [r for n, r in res.items() if n != "(fault-free)"]
    paths = write_reports(tmp_path, {"lockstep": res["(fault-free)"]}, results, P)
    suite = ET.parse(paths["junit"]).getroot().find("testsuite")
    cases = suite.findall("testcase")
    assert len(cases) == len(results) == len(KINDS)
    assert {c.get("classname") for c in cases} == {"hil.faults.lockstep"}
    assert suite.get("failures") == "0" and not suite.findall(".//failure")
    doc = json.loads(paths["json"].read_text())
    assert doc["passed"] == doc["cases"] == len(KINDS)
    md = paths["md"].read_text()
    header = next(ln for ln in md.splitlines() if ln.startswith("| fault |"))
    assert header.count("|") == 12  # 11 columns
    assert md.count("| PASS |") == len(KINDS)


def test_every_fault_kind_has_a_test_and_a_criterion() -> None:
    tested = {k.split()[0] for k in KINDS}
    assert tested == set(FAULT_KINDS)
    assert {c.criterion for c in standard_cases(AT_S, P) + extra_cases(AT_S)} == set(CRITERIA)


def test_docs_have_the_criteria_table_of_the_code() -> None:
    doc = (ROOT / "docs" / "faults.md").read_text()
    assert criteria_markdown(P) in doc
    for kind in FAULT_KINDS:
        assert f"`{kind}`" in doc, kind
    # the numbers of the TOML the doc states
    assert f"hold_periods = {P.hold_periods}" in doc
    assert f"timeout_cycles = {P.timeout_cycles:g}" in doc
    assert f"min_ok_state_invalid = {P.min_ok_state_invalid}" in doc


# --------------------------------------------------------------------------------------------
# kills with real OS processes (hil plant + hil vcu, python-can's udp_multicast)


def _udp_group() -> str | None:
    """A fresh multicast group when python-can's udp_multicast delivers here, else None."""
    from hil.can.bus import parse_bus_spec
    from hil.testing.buses import CaseBus, udp_multicast_reason

    group = f"239.{random.randint(1, 254)}.{random.randint(1, 254)}.{random.randint(1, 254)}"
    reason = udp_multicast_reason(CaseBus(parse_bus_spec(f"udp_multicast:{group}")))
    return group if reason is None else None


def _complete_until(log: Path, k_last: int) -> None:
    """Every step 0..k_last is in the log whole: the plant's frames and the VCU's four answers
    stamped with the step (lock-step)."""
    fr = read_frames(log)
    assert not fr.problems.garbage_lines
    dec = decode_frames(fr, load_dbc(), check_e2e=True)
    sync = dec.tables[SYNC]
    steps = sync.loc[sync["run_state"] == 0, "step_counter"].to_numpy(int)
    assert set(range(k_last + 1)) <= set(steps.tolist())
    for name in PLANT_MESSAGES:
        assert len(dec.tables[name]) >= k_last + 1, name
    echo = {"VCU_TorqueCmd": "torque_cmd_step", "VCU_BrakeCmd": "brake_cmd_step",
            "VCU_Demand": "status_step"}  # fmt: skip
    for name, col in echo.items():
        assert set(range(k_last + 1)) <= set(dec.tables[name][col].astype(int).tolist()), name
    assert len(dec.tables["VCU_Status"]) >= k_last + 1
    assert all(v["crc_errors"] == 0 for v in dec.e2e.values())


def _two_processes(tmp_path: Path, fault: str, group: str, capfd) -> tuple[int, str, Path]:
    """hil plant and hil vcu as two OS processes on udp_multicast (hil.rig.runner's
    run_processes, as hil run starts them), lock-step, with one fault; (exit, stderr, run)."""
    cycle = _segment_csv(tmp_path / "segment.csv", *SEGMENT)
    out = tmp_path / "run"
    out.mkdir()
    capfd.readouterr()
    code, _ = run_processes(
        ["--strategy", "even", "--cycle", cycle], parse_bus_spec(f"udp_multicast:{group}"),
        "lockstep", out, record="log", stop=threading.Event(), faults=[parse_fault(fault)],
        plant_argv=["--command-timeout", "0.5", "--peer-timeout", "3"],
        vcu_argv=["--peer-timeout", "3"],
    )  # fmt: skip
    return code, capfd.readouterr().err, out


@pytest.mark.slow
def test_killed_vcu_process_leaves_a_complete_log_and_the_plant_stops_in_one_line(
    tmp_path, capfd
) -> None:
    group = _udp_group()
    if group is None:
        pytest.skip("python-can's udp_multicast does not deliver on this host")
    code, err, out = _two_processes(tmp_path, f"kill:vcu@{AT_S:g}", group, capfd)
    k_kill = round(AT_S / CFG.dt_s)
    assert code == 3, err
    assert "Traceback" not in err
    plant_lines = [ln for ln in err.splitlines() if ln.startswith("plant:")]
    assert len(plant_lines) == 1 and "VCU silent" in plant_lines[0], err
    assert "vcu process killed by SIGKILL" in err
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "interrupted" and info["reason"].startswith("peer died: VCU silent")
    _complete_until(out / "bus.log", k_kill - 1)
    # the plant kept its trace up to where it stopped: held, then fallback braking
    trace = pd.read_parquet(out / "trace.parquet")
    fb = trace["fallback"].to_numpy(bool)
    assert not fb[:k_kill].any() and not fb[k_kill : k_kill + P.hold_periods].any()
    assert fb[k_kill + P.hold_periods :].all() and len(fb) > k_kill + P.hold_periods
    assert json.loads((out / "summary.json").read_text())["outcome"] == "interrupted"


@pytest.mark.slow
def test_killed_plant_process_leaves_a_complete_log_and_the_vcu_stops_in_one_line(
    tmp_path, capfd
) -> None:
    group = _udp_group()
    if group is None:
        pytest.skip("python-can's udp_multicast does not deliver on this host")
    code, err, out = _two_processes(tmp_path, f"kill:plant@{AT_S:g}", group, capfd)
    k_kill = round(AT_S / CFG.dt_s)
    assert code == 3, err  # a side killed by a signal: the run's exit is the peer-lost one
    assert "Traceback" not in err
    vcu_lines = [ln for ln in err.splitlines() if ln.startswith("vcu:")]
    assert len(vcu_lines) == 1 and "plant silent" in vcu_lines[0], err
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "interrupted"
    assert info["reason"] == "plant process killed by SIGKILL"
    _complete_until(out / "bus.log", k_kill - 1)
    assert json.loads((out / "vcu.json").read_text())["vcu_exit"] == 3


# --------------------------------------------------------------------------------------------
# a subset of the campaign over SocketCAN vcan0, plant and VCU as two processes (in the VM)


@pytest.mark.vcan  # in CI (issue 11: a subset of the campaign over vcan0, the VCU a process)
def test_campaign_subset_over_vcan_with_the_vcu_as_a_process(vcan_channel, tmp_path) -> None:
    """Three cases of the campaign (a VCU output lost at the plant, one corrupt VCU input, a
    VCU paused by SIGSTOP/SIGCONT) in one lock-step run over vcan0 with hil plant and hil vcu as
    two OS processes, judged by the campaign in each fault's window against the DBC-quantised
    offline run (which a fault-free lock-step run over vcan0 equals exactly, see
    tests/test_hil_vcan.py). One run: a process start costs ~2 min under the VM's emulation."""
    from hil.rig.campaign import evaluate
    from hil.sim.offline import simulate

    cycle = _segment_csv(tmp_path / "segment.csv", 10.0, 24.0)
    picks = {"drop:VCU_TorqueCmd": 2.0, "corrupt-once:DYNO_Driver": 5.0, "pause:vcu": 8.0}
    cases = []
    for name, at in picks.items():
        (c,) = select_cases(standard_cases(at, P, ("lockstep",)), [f"lockstep/{name}"])
        cases.append(c)
    out = tmp_path / "run"
    out.mkdir()
    code, _ = run_processes(
        ["--strategy", "even", "--cycle", cycle], parse_bus_spec(f"socketcan:{vcan_channel}"),
        "lockstep", out, record="log", stop=threading.Event(),
        faults=[parse_fault(f) for c in cases for f in c.faults],
        plant_argv=["--command-timeout", "0.5", "--peer-timeout", "5"],
        vcu_argv=["--peer-timeout", "5"],
    )  # fmt: skip
    assert code == 0
    cfg = CFG.with_overrides({"cycle.name": cycle, "strategy.name": "even"})
    ref = simulate(cfg, quantize=True).trace
    ref["fallback"] = False
    (tmp_path / "offline").mkdir()
    ref.to_parquet(tmp_path / "offline" / "trace.parquet")
    base = CaseResult("lockstep", None, str(tmp_path / "offline"), 0, 0.0)
    results = []
    for c in cases:
        r = CaseResult("lockstep", c, str(out), code, 0.0)
        evaluate(r, base, P, CFG.dt_s)
        # the speed bound is against a run without the earlier faults of this one: left out
        bad = [x for x in r.checks if not x[1] and x[0] != "speed"]
        assert not bad, (c.name, bad, r.measures)
        results.append(r)
    drop, once, pause = (r.measures for r in results)
    assert drop["detected_by"] == "plant rx VCU_TorqueCmd NO_NEW_DATA"
    assert drop["detect_latency_ms"] == 0 and round(drop["recover_ms"]) == 200
    assert drop["held_periods"] == P.hold_periods and drop["reaction"] == "fallback"
    assert once["detected_by"] == "vcu rx DYNO_Driver CRC_ERROR" and once["reaction"] == "held"
    assert pause["reaction"] == "fallback" and pause["held_periods"] == P.hold_periods
    assert pause["recover_ms"] <= P.min_ok_state_invalid * PERIOD_MS
    assert drop["plant_frames_sent"] == drop["logged_plant"]
    assert drop["vcu_frames_sent"] == drop["logged_vcu"]
