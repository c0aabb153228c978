"""hil.rerun.log: entity table, sinks, batch and live logging, reading .rrd files back."""

from __future__ import annotations

import argparse
import logging
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import rerun as rr

from hil.errors import HilError
from hil.rerun import log as rl

TRACE_COLUMNS = (
    "time_s, speed_desired_kmh, speed_kmh, distance_m, accel_pedal, brake_cmd, mode, "
    "drive_torque_demand_nm, brake_torque_demand_nm, alpha, em1_torque_nm, em2_torque_nm, "
    "em1_speed_rpm, em2_speed_rpm, em1_efficiency, em2_efficiency, em1_power_kw, em2_power_kw, "
    "em1_loss_kw, em2_loss_kw, friction_brake_power_kw, hyd_brake_front_nm, hyd_brake_rear_nm, "
    "battery_power_kw, battery_current_a, battery_voltage_v, soc, vcu_compute_us"
).split(", ")

BRIEF_ENTITIES = (
    "vehicle/speed/desired vehicle/speed/actual dyno/speed driver/accel_pedal "
    "driver/brake_cmd vcu/alpha vcu/mode vcu/drive_torque_demand vcu/brake_torque_demand "
    "vcu/compute_us em1/torque em2/torque em1/speed em2/speed em1/efficiency em2/efficiency "
    "em1/loss em2/loss brakes/friction_power battery/soc dyno/soc battery/current "
    "battery/voltage battery/power"
).split()


def synthetic_trace(n: int = 600, dt: float = 0.1, seed: int = 1) -> pd.DataFrame:
    """A trace with exactly the architecture.md columns and plausible values."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    speed = 30 + 20 * np.sin(t / 10)
    df = pd.DataFrame({c: rng.random(n) for c in TRACE_COLUMNS})
    df["time_s"] = t
    df["speed_desired_kmh"] = speed
    df["speed_kmh"] = speed + rng.normal(0, 0.2, n)
    df["alpha"] = rng.uniform(0, 0.5, n)
    df["mode"] = rng.integers(0, 5, n).astype(float)
    df["soc"] = 0.9 - 1e-5 * np.arange(n)
    return df


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_entity_table_covers_trace_and_brief():
    # every trace column but time has an entity; every entity the brief lists is there, once
    assert set(TRACE_COLUMNS) - set(rl.TRACE_ENTITIES) == {"time_s"}
    assert set(BRIEF_ENTITIES) <= set(rl.TRACE_ENTITIES.values())
    assert len(set(rl.TRACE_ENTITIES.values())) == len(rl.TRACE_ENTITIES) == len(rl.CHANNELS)
    assert rl.TRACE_ENTITIES["alpha"] == "vcu/alpha"
    assert rl.TRACE_ENTITIES["speed_dyno_kmh"] == "dyno/speed"
    assert rl.TRACE_ENTITIES["soc_dyno"] == "dyno/soc"


def test_blueprint_views_show_the_brief_entities():
    shown: set[str] = set()
    for _tab, _title, entities in rl.BLUEPRINT_VIEWS:
        for e in entities:
            if e.endswith("/**"):
                shown |= {x for x in rl.TRACE_ENTITIES.values() if x.startswith(e[:-2])}
            else:
                assert e in rl.TRACE_ENTITIES.values(), e
                shown.add(e)
    assert set(BRIEF_ENTITIES) <= shown
    assert isinstance(rl.default_blueprint(), rr.blueprint.Blueprint)


BATCH = pytest.mark.parametrize("batch", [False, True], ids=["python", "native"])


@BATCH
def test_log_trace_round_trip(tmp_path: Path, batch: bool):
    trace = synthetic_trace()
    path = tmp_path / "run.rrd"
    rec = rl.open_recording("hil_test", "rt-1", rl.RerunOptions(save=path), batch=batch)
    assert isinstance(rec, rr.RecordingStream) != batch
    assert rl.log_trace(rec, trace) == len(TRACE_COLUMNS) - 1
    rl.close_recording(rec)
    assert path.stat().st_size > 10_000

    back = rl.read_rrd(path, ["vcu/alpha", "vehicle/speed/actual", "battery/soc"])
    assert len(back) == 600
    np.testing.assert_allclose(back["time_s"], trace["time_s"], atol=1e-9)
    np.testing.assert_allclose(back["vcu/alpha"], trace["alpha"], rtol=1e-7, atol=0)
    np.testing.assert_allclose(back["vehicle/speed/actual"], trace["speed_kmh"], rtol=1e-7)
    np.testing.assert_allclose(back["battery/soc"], trace["soc"], rtol=1e-7)

    everything = rl.read_rrd(path)
    expected = {rl.TRACE_ENTITIES[c] for c in TRACE_COLUMNS if c != "time_s"}
    assert expected <= set(everything.columns)
    assert everything["vcu/mode"].to_numpy() == pytest.approx(trace["mode"].to_numpy())


@BATCH
def test_rrd_carries_the_blueprint(tmp_path: Path, batch: bool):
    path = tmp_path / "bp.rrd"
    rec = rl.open_recording("hil_test", "bp-1", rl.RerunOptions(save=path), batch=batch)
    rl.log_trace(rec, synthetic_trace(50))
    rl.close_recording(rec)
    out = subprocess.run(
        [sys.executable, "-m", "rerun", "rrd", "print", "-vvv", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    ).stdout
    assert "Blueprint" in out and "Recording" in out
    assert "Torque split alpha" in out and rl.TIMELINE in out
    for tab, title, _ in rl.BLUEPRINT_VIEWS:  # every view and tab, and the series labels
        assert tab in out and title in out, title
    assert "EM1 (rear) [Nm]" in out and "SOC (dyno)" in out


@BATCH
def test_log_trace_leaves_nan_out_and_needs_time(tmp_path: Path, batch: bool):
    trace = synthetic_trace(20)
    trace.loc[5:9, "alpha"] = np.nan
    path = tmp_path / "nan.rrd"
    rec = rl.open_recording("hil_test", "nan-1", rl.RerunOptions(save=path), batch=batch)
    rl.log_trace(rec, trace)
    rl.close_recording(rec)
    back = rl.read_rrd(path, ["vcu/alpha"])
    assert int(back["vcu/alpha"].notna().sum()) == 15
    with pytest.raises(HilError, match="time_s"):
        rl.log_trace(rec, trace.drop(columns="time_s"))


def test_step_logger_round_trip(tmp_path: Path):
    trace = synthetic_trace(100)
    path = tmp_path / "live.rrd"
    rec = rl.open_recording("hil_test", "live-1", rl.RerunOptions(save=path))
    logger = rl.StepLogger(rec)
    for row in trace.to_dict("records"):
        logger.log_step(row["time_s"], row)
    rl.close_recording(rec)
    assert logger.steps == 100
    back = rl.read_rrd(path, ["vcu/alpha", "em2/torque"])
    np.testing.assert_allclose(back["time_s"], trace["time_s"], atol=1e-9)
    np.testing.assert_allclose(back["vcu/alpha"], trace["alpha"], rtol=1e-7)
    np.testing.assert_allclose(back["em2/torque"], trace["em2_torque_nm"], rtol=1e-7)


def test_step_logger_is_cheap(tmp_path: Path):
    rec = rl.open_recording("hil_test", "cost-1", rl.RerunOptions(save=tmp_path / "c.rrd"))
    logger = rl.StepLogger(rec)
    row = {c: 1.0 for c in TRACE_COLUMNS}
    for k in range(50):  # warm-up
        logger.log_step(k * 0.1, row)
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        for k in range(200):
            logger.log_step(k * 0.1, row)
        best = min(best, (time.perf_counter() - t0) / 200)
    rl.close_recording(rec)
    # 27 scalars per step; the target is < 1 ms/step, allow a loaded CI machine 3x
    assert best < 3e-3


def test_two_processes_one_recording_id_merge(tmp_path: Path):
    """Plant and VCU write their own .rrd with the shared recording id; read back as one."""
    trace = synthetic_trace(200)
    plant_cols = ["time_s", "speed_kmh", "soc", "em1_torque_nm"]
    vcu_cols = ["time_s", "alpha", "mode", "drive_torque_demand_nm"]
    files = []
    for name, cols in (("plant", plant_cols), ("vcu", vcu_cols)):
        path = tmp_path / f"{name}.rrd"
        code = (
            "import sys, pandas as pd; from pathlib import Path; from hil.rerun import log as rl;"
            "df = pd.read_parquet(sys.argv[1]);"
            "rec = rl.open_recording('hil', 'shared-42', rl.RerunOptions(save=Path(sys.argv[2])));"
            "rl.log_trace(rec, df); rl.close_recording(rec)"
        )
        src = tmp_path / f"{name}.parquet"
        trace[cols].to_parquet(src)
        subprocess.run(
            [sys.executable, "-c", code, str(src), str(path)],
            check=True,
            timeout=120,
            cwd=Path(__file__).resolve().parents[1],
        )
        files.append(path)
    merged = rl.read_rrd(files, ["vcu/alpha", "vehicle/speed/actual", "em1/torque", "vcu/mode"])
    assert len(merged) == 200
    np.testing.assert_allclose(merged["vcu/alpha"], trace["alpha"], rtol=1e-7)
    np.testing.assert_allclose(merged["vehicle/speed/actual"], trace["speed_kmh"], rtol=1e-7)
    np.testing.assert_allclose(merged["em1/torque"], trace["em1_torque_nm"], rtol=1e-7)


def test_different_recording_ids_are_refused(tmp_path: Path):
    files = []
    for rid in ("a-1", "b-2"):
        path = tmp_path / f"{rid}.rrd"
        rec = rl.open_recording("hil", rid, rl.RerunOptions(save=path))
        rl.log_trace(rec, synthetic_trace(10))
        rl.close_recording(rec)
        files.append(path)
    with pytest.raises(HilError, match="2 recordings"):
        rl.read_rrd(files)
    with pytest.raises(HilError, match="does not exist"):
        rl.read_rrd(tmp_path / "missing.rrd")


def _parse(argv: list[str]) -> rl.RerunOptions:
    parser = argparse.ArgumentParser()
    rl.add_rerun_arguments(parser)
    return parser.parse_args(argv).rerun


def test_rerun_arguments():
    assert _parse([]) == rl.RerunOptions()
    assert not _parse([]).enabled
    opts = _parse(["--rerun", "save", "out/a.rrd", "--rerun", "spawn", "--rerun", "connect"])
    assert opts == rl.RerunOptions(
        save=Path("out/a.rrd"), spawn=True, connect="rerun+http://127.0.0.1:9876/proxy"
    )
    assert _parse(["--rerun", "connect", "10.0.0.2:9000"]).connect == "10.0.0.2:9000"
    assert _parse(["--rerun", "connect=h:1"]).connect == "h:1"
    assert _parse(["--rerun-url", "rerun://x:5/proxy"]).connect == "rerun://x:5/proxy"
    saved = _parse(["--rerun", "save"]).save
    assert saved is not None and saved.parent == Path("recordings") and saved.suffix == ".rrd"
    for bad in (["--rerun", "show"], ["--rerun", "spawn", "x"], ["--rerun", "save", "a", "b"]):
        with pytest.raises(SystemExit):
            _parse(bad)


def test_normalize_url():
    assert rl.normalize_url("127.0.0.1:9000") == "rerun+http://127.0.0.1:9000/proxy"
    assert rl.normalize_url("http://viewer") == "rerun+http://viewer:9876/proxy"
    assert rl.normalize_url("rerun+https://a.b:443/proxy") == "rerun+https://a.b:443/proxy"
    with pytest.raises(HilError, match="--rerun connect"):
        rl.normalize_url("ftp://x")


def test_save_path_must_be_rrd(tmp_path: Path):
    with pytest.raises(HilError, match=r"\.rrd"):
        rl.open_recording("hil", "x", rl.RerunOptions(save=tmp_path / "a.csv"))


def test_unreachable_viewer_warns_and_run_goes_on(tmp_path: Path, caplog):
    port = _free_port()  # nothing listens there
    path = tmp_path / "u.rrd"
    t0 = time.perf_counter()
    with caplog.at_level(logging.WARNING, logger="hil.rerun.log"):
        rec = rl.open_recording(
            "hil", "u-1", rl.RerunOptions(save=path, connect=f"127.0.0.1:{port}")
        )
        rl.log_trace(rec, synthetic_trace(30))
        rl.close_recording(rec)
    assert time.perf_counter() - t0 < 5.0
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and f"127.0.0.1:{port}" in warnings[0].getMessage()
    assert len(rl.read_rrd(path, ["vcu/alpha"])) == 30


def test_unreachable_viewer_only_gives_a_disabled_stream(caplog):
    with caplog.at_level(logging.WARNING, logger="hil.rerun.log"):
        rec = rl.open_recording("hil", "u-2", rl.RerunOptions(connect=f"127.0.0.1:{_free_port()}"))
    assert not rec.is_enabled()
    rl.log_trace(rec, synthetic_trace(5))  # a no-op, no error


def test_save_and_connect_at_once(tmp_path: Path):
    """A gRPC proxy (what a viewer hosts) in this process; the recording tees to it and a file."""
    port = _free_port()
    proxy = rr.RecordingStream("viewer_stand_in")
    proxy.set_sinks(rr.GrpcServerSink(bind_ip="127.0.0.1", port=port))
    for _ in range(50):
        try:
            socket.create_connection(("127.0.0.1", port), 0.2).close()
            break
        except OSError:
            time.sleep(0.05)
    path = tmp_path / "tee.rrd"
    rec = rl.open_recording("hil", "tee-1", rl.RerunOptions(save=path, connect=f"127.0.0.1:{port}"))
    logger = rl.StepLogger(rec)
    for row in synthetic_trace(40).to_dict("records"):
        logger.log_step(row["time_s"], row)
    rl.close_recording(rec, timeout_s=5)
    proxy.disconnect()
    assert len(rl.read_rrd(path, ["vcu/alpha"])) == 40


def test_spawn_without_display_is_one_warning(tmp_path: Path, caplog, monkeypatch):
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    path = tmp_path / "s.rrd"
    t0 = time.perf_counter()
    with caplog.at_level(logging.WARNING, logger="hil.rerun.log"):
        rec = rl.open_recording(
            "hil", "s-1", rl.RerunOptions(save=path, spawn=True), spawn_port=_free_port()
        )
        rl.log_trace(rec, synthetic_trace(10))
        rl.close_recording(rec)
    assert time.perf_counter() - t0 < 3.0
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "no display" in warnings[0]
    assert len(rl.read_rrd(path, ["vcu/alpha"])) == 10


def test_spawn_uses_a_viewer_already_listening(tmp_path: Path, monkeypatch):
    port = _free_port()
    proxy = rr.RecordingStream("viewer_stand_in")
    proxy.set_sinks(rr.GrpcServerSink(bind_ip="127.0.0.1", port=port))
    for _ in range(50):
        try:
            socket.create_connection(("127.0.0.1", port), 0.2).close()
            break
        except OSError:
            time.sleep(0.05)
    monkeypatch.delenv("DISPLAY", raising=False)  # no spawn attempted: the port answers
    rec = rl.open_recording("hil", "s-2", rl.RerunOptions(spawn=True), spawn_port=port)
    assert rec.is_enabled()
    rl.log_trace(rec, synthetic_trace(10))
    rl.close_recording(rec, timeout_s=5)
    proxy.disconnect()
