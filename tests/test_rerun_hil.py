"""hil.rerun.live: a HIL run's plant and VCU log into one recording; decoded logs join it."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hil.can.bus import open_bus
from hil.can.supervision import E2EState
from hil.cli import build_parser
from hil.logs.decode import decode_log
from hil.rerun import live as rh
from hil.rerun.log import RerunOptions, read_rrd
from hil.rig.nodes import PlantNode, VcuNode
from hil.sim.config import load_config

from .test_rerun_log import driving_alpha

ROOT = Path(__file__).resolve().parents[1]
STEPS = 600  # the 60 s cycle at 0.1 s


def write_cycle(path: Path) -> Path:
    """60 s: accelerate to 50 km/h, hold, brake to a stop."""
    t = np.arange(0.0, 61.0, 1.0)
    v = np.interp(t, [0, 10, 25, 35, 50, 60], [0, 30, 50, 50, 15, 0])
    pd.DataFrame({"time_s": t, "speed_kmh": v}).to_csv(path, index=False)
    return path


def hil(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hil.cli", *args], cwd=ROOT, text=True,
                          capture_output=True, timeout=timeout)  # fmt: skip


@pytest.fixture(scope="module")
def hil_run(tmp_path_factory):
    """``hil run --threads --bus virtual:<unique> --rerun save`` of the 60 s cycle."""
    tmp = tmp_path_factory.mktemp("rerun_hil")
    cycle = write_cycle(tmp / "c60.csv")
    out = tmp / "run"
    p = hil("run", "--threads", "--bus", f"virtual:rr{time.monotonic_ns()}", "--cycle", str(cycle),
            "--strategy", "table", "--out", str(out), "--rerun", "save")  # fmt: skip
    assert p.returncode == 0, p.stderr
    return out, p


def test_hil_run_both_sides_into_one_recording(hil_run):
    out, p = hil_run
    trace = pd.read_parquet(out / "trace.parquet")
    summary = json.loads((out / "summary.json").read_text())
    assert len(trace) == STEPS
    rid = summary["rerun_recording_id"]
    assert f"rerun: recording {rid} -> {out / 'plant.rrd'}, {out / 'vcu.rrd'}" in p.stdout
    entities = ["vcu/alpha", "vcu/mode", "battery/soc", "vehicle/speed/actual", "em1/torque",
                "vcu/inputs/soc", "vcu/drive_torque_demand", "vcu/compute_us"]  # fmt: skip
    back = read_rrd([out / "plant.rrd", out / "vcu.rrd"], entities)
    assert len(back) == STEPS
    np.testing.assert_allclose(back["time_s"], trace["time_s"], atol=1e-9)
    # the VCU logs its own alpha; the trace has it through VCU_Status (resolution 1e-4)
    assert np.ptp(trace["alpha"]) > 0.05  # the split really moves
    # alpha only where it has a meaning (driving), a gap elsewhere
    np.testing.assert_allclose(back["vcu/alpha"], driving_alpha(trace), rtol=0, atol=1e-4)
    np.testing.assert_array_equal(back["vcu/mode"], trace["mode"])
    np.testing.assert_allclose(back["vcu/drive_torque_demand"], trace["drive_torque_demand_nm"],
                               rtol=0, atol=0.01)  # fmt: skip
    # the plant logs its own StepRecord: exactly the trace (SOC in percent)
    np.testing.assert_allclose(back["battery/soc"], 100 * trace["soc"], rtol=1e-12)
    np.testing.assert_allclose(back["vehicle/speed/actual"], trace["speed_kmh"], rtol=1e-12)
    np.testing.assert_allclose(back["em1/torque"], trace["em1_torque_nm"], rtol=1e-12)
    # what the VCU saw at step k: the SOC at the end of step k-1, through BMS_Status (1e-4)
    np.testing.assert_allclose(back["vcu/inputs/soc"][1:], trace["soc"][:-1], rtol=0, atol=1e-4)
    assert back["vcu/compute_us"].between(0, 1e5).all()
    # the added cost per step, measured in the loop (target < 1 ms per step at 10 Hz)
    for side in ("plant", "vcu"):
        assert summary[f"rerun_{side}_steps"] == STEPS
        assert summary[f"rerun_{side}_batch_steps"] == rh.BATCH_STEPS
        assert summary[f"rerun_{side}_batches"] >= STEPS // rh.BATCH_STEPS
        assert 0 < summary[f"rerun_{side}_us_per_step"] < 1000


def read_on(path: Path, entity: str, timeline: str) -> pd.Series:
    """One scalar entity of an .rrd file on any timeline (index: seconds)."""
    import rerun as rr

    with rr.server.Server(host="127.0.0.1", datasets={"d": [str(path.resolve())]}) as srv:
        dataset = srv.client().get_dataset("d")
        raw = dataset.filter_contents([f"/{entity}"]).reader(index=timeline).to_pandas()
    col = next(c for c in raw.columns if str(c).endswith(":Scalars:scalars"))
    values = [np.nan if v is None else float(np.asarray(v).ravel()[0]) for v in raw[col]]
    t = raw[timeline].dt.total_seconds().to_numpy()
    return pd.Series(values, index=t).dropna().sort_index(kind="stable")


def test_hil_decode_joins_the_run_recording(hil_run):
    out, _ = hil_run
    p = hil("decode", str(out / "bus.log"), "--rerun", "save")
    assert p.returncode == 0, p.stderr
    rid = json.loads((out / "summary.json").read_text())["rerun_recording_id"]
    assert re.search(
        rf"rerun: \d+ signals as can/<message>/<signal> -> .*bus\.rrd \(recording {rid}\)", p.stdout
    )
    decoded = decode_log(out / "bus.log")
    # bus.rrd alone, on can_time: every frame's value at its time since the first frame
    t0 = min(t.index.min() for t in decoded.tables.values() if len(t))
    for msg, sig in (("VCU_Status", "alpha"), ("BMS_Status", "soc"), ("VCU_Status", "mode"),
                     ("DYNO_Sync", "step_counter"), ("VCU_TorqueCmd", "em1_torque_cmd_nm")):  # fmt: skip
        entity = f"can/{msg}/{sig}"
        back = read_on(out / "bus.rrd", entity, rh.CAN_TIMELINE)
        want = decoded.tables[msg][sig]
        assert len(back) == len(want) >= STEPS
        np.testing.assert_allclose(back.index, want.index - t0, rtol=0, atol=1e-6)
        np.testing.assert_allclose(back.to_numpy(), want.to_numpy(np.float64), rtol=1e-12)
    # with the run's files: one recording; a VCU_Status answering sync k sits at (k + 1) x 0.1 s,
    # where the plant put the trace row that used it
    trace = pd.read_parquet(out / "trace.parquet")
    both = read_rrd([out / "plant.rrd", out / "vcu.rrd", out / "bus.rrd"],
                    ["battery/soc", "can/VCU_Status/alpha", "vcu/alpha"])  # fmt: skip
    rows = both.dropna(subset=["battery/soc"]).drop_duplicates("time_s", keep="last")
    assert len(rows) == STEPS
    np.testing.assert_allclose(rows["can/VCU_Status/alpha"], trace["alpha"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(rows["vcu/alpha"], driving_alpha(trace), rtol=0, atol=1e-4)


def test_connect_to_no_viewer_is_one_warning_and_the_run_completes(tmp_path: Path):
    cycle = write_cycle(tmp_path / "c60.csv")
    out = tmp_path / "run"
    p = hil("run", "--threads", "--bus", f"virtual:nc{time.monotonic_ns()}", "--cycle", str(cycle),
            "--out", str(out), "--record", "none", "--rerun", "connect", "rerun+http://127.0.0.1:9")  # fmt: skip
    assert p.returncode == 0, p.stderr
    warnings = [line for line in p.stderr.splitlines() if "warning" in line.lower()]
    assert len(warnings) == 1, p.stderr
    assert "127.0.0.1:9" in warnings[0]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == STEPS
    assert not list(out.glob("*.rrd"))
    assert "rerun_plant_steps" not in summary


def _parse(*argv: str):
    return build_parser(argv[0]).parse_args(list(argv))


def test_run_options_become_child_options(tmp_path: Path):
    args = _parse("run", "--rerun", "save")
    assert args.rerun.save == rh.RUN_FOLDER and args.rerun_recording_id is None
    hr = rh.run_rerun(args.rerun, "rid-7", tmp_path)
    assert hr.plant.save == tmp_path / "plant.rrd" and hr.vcu.save == tmp_path / "vcu.rrd"
    for side in ("plant", "vcu"):
        child = _parse(side, *hr.child_argv(side))
        assert child.rerun == hr.side(side)
        assert child.rerun_recording_id == "rid-7"
    explicit = rh.run_rerun(_parse("run", "--rerun", "save", "x/y.rrd").rerun, None, tmp_path)
    assert explicit.files() == [Path("x/y-plant.rrd"), Path("x/y-vcu.rrd")]
    assert len(explicit.recording_id) == 36  # a fresh uuid
    assert rh.run_rerun(RerunOptions(), None, tmp_path) is None
    # a standalone side: save alone goes to its default
    opts = _parse("plant", "--rerun", "save", "--rerun-recording-id", "r1")
    hr = rh.side_rerun("plant", opts.rerun, opts.rerun_recording_id, tmp_path / "plant.rrd")
    assert (hr.recording_id, hr.plant.save, hr.vcu.enabled) == ("r1", tmp_path / "plant.rrd", False)


@pytest.mark.parametrize("batch_steps", [None, 1])
def test_realtime_live_logging(tmp_path: Path, batch_steps):
    """Real-time: batches every BATCH_WALL_S (10 steps), or one ``log`` per step; the VCU
    stamps the plant's latest sync step."""
    cfg = load_config(overrides={"cycle.name": str(write_cycle(tmp_path / "c.csv"))})
    hr = rh.HilRerun("rt-1", RerunOptions(save=tmp_path / "plant.rrd"),
                     RerunOptions(save=tmp_path / "vcu.rrd"), batch_steps=batch_steps)  # fmt: skip
    ch = f"virtual:rt{time.monotonic_ns()}"
    vbus, pbus = open_bus(ch), open_bus(ch)
    vcu = VcuNode(cfg, vbus, clock="realtime")
    plant = PlantNode(cfg, pbus, clock="realtime", max_steps=20)
    vlive, plive = rh.attach(vcu, hr), rh.attach(plant, hr)
    t = threading.Thread(target=vcu.run, daemon=True)
    t.start()
    try:
        trace, _ = plant.run()
        t.join(timeout=20)
    finally:
        vbus.shutdown()
        pbus.shutdown()
    vstats, pstats = vlive.close(), plive.close()
    assert pstats["rerun_plant_steps"] == 20 and vstats["rerun_vcu_steps"] == vcu.steps >= 15
    if batch_steps == 1:
        assert (pstats["rerun_plant_batches"], vstats["rerun_vcu_batches"]) == (20, vcu.steps)
    else:  # 2 s of run, a batch every BATCH_WALL_S = 1 s of wall time, and the rest at close
        assert 2 <= pstats["rerun_plant_batches"] <= 3 and 2 <= vstats["rerun_vcu_batches"] <= 3
    # The cost per step is measured (a figure for bench/, not a pass mark: it swings with load).
    assert pstats["rerun_plant_us_per_step"] > 0 and vstats["rerun_vcu_us_per_step"] > 0
    back = read_rrd([tmp_path / "plant.rrd", tmp_path / "vcu.rrd"], ["battery/soc", "vcu/mode"])
    soc = back.dropna(subset=["battery/soc"])
    np.testing.assert_allclose(soc["time_s"], trace["time_s"], atol=1e-9)
    np.testing.assert_allclose(soc["battery/soc"], 100 * trace["soc"], rtol=1e-12)
    # every VCU step at the end of the plant step it answered: the steps answering the syncs the
    # plant repeats before step 0 (it waits for the VCU) share step 0's time
    vcu_t = back.dropna(subset=["vcu/mode"])["time_s"].to_numpy()  # alpha may be a gap
    assert 15 <= len(vcu_t) <= vcu.steps
    np.testing.assert_allclose(vcu_t, np.round(vcu_t * 10) / 10, atol=1e-9)  # on the 0.1 s grid
    assert vcu_t.min() >= 0.1 - 1e-9 and vcu_t.max() <= 20 * 0.1 + 1e-9


def test_sim_rerun_save_defaults_to_the_run_folder(tmp_path: Path):
    cycle = write_cycle(tmp_path / "c60.csv")
    out = tmp_path / "sim"
    p = hil("sim", "--cycle", str(cycle), "--out", str(out), "--no-compare", "--quiet",
            "--rerun", "save")  # fmt: skip
    assert p.returncode == 0, p.stderr
    trace = pd.read_parquet(out / "trace.parquet")
    back = read_rrd(out / "run.rrd", ["battery/soc"])
    np.testing.assert_allclose(back["battery/soc"], 100 * trace["soc"], rtol=1e-12)


def test_hil_blueprint_shows_what_the_vcu_logs():
    in_views = {e for v in (*rh.rl.BLUEPRINT_VIEWS, *rh.HIL_VIEWS) for e in v.entities}
    vcu = [e for _, e in rh._VCU_OUTPUTS] + [rh.VCU_COMPUTE_ENTITY]
    vcu += [rh.VCU_INPUTS_PREFIX + f for f in ("accel_pedal", "brake_cmd", "soc", "inputs_valid")]
    assert set(vcu) <= in_views
    plant = {e for _, e, _ in rh._plant_channels()}
    assert {"vehicle/speed/desired", "vehicle/speed/actual", "em1/torque", "battery/soc"} <= plant
    assert len(plant) == 22 and not any(e.startswith("vcu/") for e in plant)
    tabs = rh.hil_blueprint().root_container.contents
    assert [t.name for t in tabs] == ["Overview", "Battery, brakes, VCU", "VCU on the bus"]


def test_hil_replay_logs_the_played_log(hil_run, tmp_path: Path):
    out, _ = hil_run
    rrd = tmp_path / "replay.rrd"
    p = hil("replay", str(out / "bus.log"), "--bus", f"virtual:rp{time.monotonic_ns()}",
            "--speed", "0", "--rerun", "save", str(rrd))  # fmt: skip
    assert p.returncode == 0, p.stderr
    rid = json.loads((out / "summary.json").read_text())["rerun_recording_id"]
    assert f"(recording {rid})" in p.stdout
    decoded = decode_log(out / "bus.log")
    back = read_on(rrd, "can/VCU_Status/alpha", rh.CAN_TIMELINE)
    want = decoded.tables["VCU_Status"]["alpha"]
    assert len(back) == len(want) >= STEPS
    np.testing.assert_allclose(back.to_numpy(), want.to_numpy(np.float64), rtol=1e-12)


def read_states(path: Path | list[Path], entity: str) -> pd.Series:
    """The ``StateChange`` names of one entity (index: sim_time seconds), as logged."""
    import rerun as rr

    files = [path] if isinstance(path, Path) else path
    with rr.server.Server(host="127.0.0.1", datasets={"d": [str(files[0].resolve())]}) as srv:
        dataset = srv.client().get_dataset("d")
        raw = dataset.filter_contents([f"/{entity}"]).reader(index=rh.TIMELINE).to_pandas()
    col = next(c for c in raw.columns if str(c).endswith("StateChange:state"))
    rows = [(t, v) for t, v in zip(raw[rh.TIMELINE].dt.total_seconds(), raw[col], strict=True)
            if v is not None]  # fmt: skip
    return pd.Series([str(v[0]) for _, v in rows], index=[t for t, _ in rows])


def test_hil_run_logs_the_fault_reaction_live(tmp_path: Path):
    """A dropped VCU_TorqueCmd: the plant logs, step by step, its fallback, the E2E state of
    each VCU message (numbers and named lanes) and the active fault (a text lane)."""
    cycle = write_cycle(tmp_path / "c60.csv")
    out = tmp_path / "run"
    p = hil("run", "--threads", "--bus", f"virtual:fr{time.monotonic_ns()}", "--cycle", str(cycle),
            "--strategy", "table", "--out", str(out), "--record", "none",
            "--fault", "drop:VCU_TorqueCmd@10+1", "--rerun", "save")  # fmt: skip
    assert p.returncode == 0, p.stderr
    trace = pd.read_parquet(out / "trace.parquet")
    assert trace["fallback"].any() and (trace["fault"] != "").any()  # the fault took effect
    columns = {"fallback": "faults/fallback"}
    for c in trace.columns:
        if c.startswith("e2e_status_"):
            columns[c] = "faults/e2e_status/" + c.removeprefix("e2e_status_")
        elif c.startswith("e2e_"):
            columns[c] = "faults/e2e/" + c.removeprefix("e2e_")
    # fallback, the E2E state and (when the node keeps it) the frame check of 4 VCU messages
    assert len(columns) in (1 + 4, 1 + 2 * 4)
    back = read_rrd(out / "plant.rrd", list(columns.values()))
    assert len(back) == STEPS
    np.testing.assert_allclose(back["time_s"], trace["time_s"], atol=1e-9)
    for column, entity in columns.items():  # the numbers, step by step, as the trace has them
        np.testing.assert_array_equal(back[entity], trace[column].astype(float), err_msg=entity)
    # the lanes: the names where they change
    on = trace["fault"] != ""
    t_on, t_off = trace["time_s"][on].iloc[0], trace["time_s"][~on & (trace.index > on.idxmax())]
    active = read_states(out / "plant.rrd", "faults/active")
    assert list(active) == [trace["fault"][on].iloc[0], ""]
    np.testing.assert_allclose(active.index, [t_on, t_off.iloc[0]], atol=0.1 + 1e-9)  # a step
    fallback = read_states(out / "plant.rrd", "faults/fallback")
    assert list(fallback)[:2] == ["", "FALLBACK"] and fallback.index[1] >= t_on - 1e-9
    e2e = read_states(out / "plant.rrd", "faults/e2e/VCU_TorqueCmd")
    names = [str(s.name) for s in E2EState]
    want = [names[int(v)] for v in trace["e2e_VCU_TorqueCmd"]]
    changes = [w for i, w in enumerate(want) if i == 0 or w != want[i - 1]]
    assert list(e2e) == changes and "INVALID" in changes
