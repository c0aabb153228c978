"""Bounded memory for HIL runs (issue 12): the HIL plant (hil run / hil plant, either clock)
streams its trace to the run folder in row groups with the offline path's TraceWriter and
TraceSummary once a run is long enough (cycle.repeat); ``hil sim`` passes its trace path, so
it streams too."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from hil.can.bus import open_bus, parse_bus_spec
from hil.rig.nodes import PlantNode, VcuNode
from hil.rig.runner import run_threads
from hil.sim.config import load_config
from hil.sim.offline import STREAM_STEPS, TRACE_CHUNK_STEPS, simulate
from tests.sims import run_pair

ROOT = Path(__file__).resolve().parent.parent
_ids = itertools.count()
#: summary figures that depend on wall-clock timing (or the process), not on the run
TIMING = ("wall_s", "hil_wall_s", "x_real_time", "vcu_compute_median_us", "vcu_compute_p99_us",
          "compute_s_per_sim_s", "vcu_wall_s", "vcu_step_median_us", "vcu_step_p99_us",
          "vcu_exit",
          # frame counts: step 0 is re-sent (0.2 s) until the VCU thread is there to answer
          "plant_frames_sent", "plant_rx", "plant_e2e")  # fmt: skip
STEPS = 12_500  # NEDC twice (cycle.repeat = 2): the run crosses into the second copy
CHUNK = 997


def in_memory(cfg, max_steps: int):
    """The same lock-step run with the trace held (builtin VCU in a thread, virtual bus)."""
    trace, summary, _, plant = run_pair(cfg, max_steps=max_steps)
    assert not plant.streaming
    return trace, summary


def test_hil_run_streams_its_trace_in_row_groups_equal_to_the_in_memory_run(tmp_path):
    cfg = load_config(overrides={"cycle.repeat": 2, "strategy.name": "even"})
    out = tmp_path / "run"
    t0 = time.monotonic()
    # as `hil run` on the virtual bus: the plant writes out/trace.parquet itself, streamed
    code, summary = run_threads(cfg, parse_bus_spec(f"virtual:stream{time.monotonic_ns()}"),
                                "lockstep", out, record=None,
                                plant_kw={"max_steps": STEPS, "stream_steps": 0,
                                          "chunk_steps": CHUNK})  # fmt: skip
    wall = time.monotonic() - t0
    assert code == 0
    assert not (out / "trace.parquet.part").exists()
    meta = pq.ParquetFile(out / "trace.parquet").metadata
    assert meta.num_rows == STEPS and meta.num_row_groups == -(-STEPS // CHUNK) == 13
    back = pd.read_parquet(out / "trace.parquet")
    ref, ref_summary = in_memory(cfg, STEPS)
    print(f"streamed HIL run of {STEPS} steps: {wall:.1f} s")
    assert list(back.columns) == list(ref.columns)
    assert list(back.dtypes) == list(ref.dtypes)
    for col in ref.columns:
        if col != "vcu_compute_us":
            np.testing.assert_array_equal(back[col].to_numpy(), ref[col].to_numpy(), err_msg=col)
    assert back["time_s"].iloc[-1] == pytest.approx(STEPS * 0.1)
    assert (back["e2e_VCU_TorqueCmd"].iloc[5:] == back["e2e_VCU_TorqueCmd"].iloc[-1]).all()
    # the summary folded in part by part: the in-memory run's (timing figures aside)
    on_disk = json.loads((out / "summary.json").read_text())
    for key, value in ref_summary.items():
        if key in TIMING or key.startswith("vcu_"):
            continue
        if isinstance(value, float):
            assert on_disk[key] == pytest.approx(value, rel=1e-12, abs=1e-12), key
        else:
            assert on_disk[key] == value, key
    assert on_disk["steps"] == STEPS and on_disk["plant_fallback_steps"] == 0
    assert on_disk["vcu_steps"] == STEPS and on_disk["vcu_safe_state_steps"] == 0
    one_km = load_config().cycle().distance_km  # the run goes on into the second NEDC
    assert one_km < on_disk["distance_km"] < 1.1 * one_km


def test_short_runs_keep_their_trace_in_memory_and_write_it(tmp_path):
    cfg = load_config(overrides={"strategy.name": "even"})
    path = tmp_path / "t.parquet"
    ch = f"virtual:short{time.monotonic_ns()}"
    vbus, pbus = open_bus(ch), open_bus(ch)
    t = threading.Thread(target=VcuNode(cfg, vbus).run, daemon=True)
    t.start()
    try:
        plant = PlantNode(cfg, pbus, max_steps=300, trace_path=path)
        assert not plant.streaming and plant.n_steps == 300 <= STREAM_STEPS
        trace, summary = plant.run()
    finally:
        t.join(timeout=20)
        vbus.shutdown()
        pbus.shutdown()
    assert trace is not None and summary["steps"] == 300
    pd.testing.assert_frame_equal(pd.read_parquet(path), trace)


def test_hil_sim_streams_a_long_cycle(tmp_path):
    # NEDC x 9: 106 110 steps, over the 100k threshold; the single-motor reference streams too
    out = tmp_path / "sim"
    r = subprocess.run([sys.executable, "-m", "hil.cli", "sim", "--set", "cycle.repeat=9",
                        "--strategy", "even", "--set", "battery.capacity_ah=1000", "--quiet",
                        "--out", str(out)], capture_output=True, text=True, timeout=600,
                       cwd=ROOT)  # fmt: skip
    assert r.returncode == 0, r.stderr
    n = 9 * 11790
    f = pq.ParquetFile(out / "trace.parquet")
    assert f.metadata.num_rows == n and f.metadata.num_row_groups == -(-n // TRACE_CHUNK_STEPS)
    s = json.loads((out / "summary.json").read_text())
    one = simulate(load_config(overrides={"strategy.name": "even", "battery.capacity_ah": 1000}))
    assert s["duration_s"] == pytest.approx(n * 0.1)
    assert s["distance_km"] == pytest.approx(9 * one.summary["distance_km"], rel=1e-4)
    assert s["consumption_kwh_per_100km"] == pytest.approx(
        one.summary["consumption_kwh_per_100km"], rel=0.02
    )
    assert 5 < s["saving_vs_single_pct"] < 20
    first = f.read_row_group(0).to_pandas()
    np.testing.assert_array_equal(first["soc"].to_numpy(),
                                  one.trace["soc"].to_numpy()[: len(first)])  # fmt: skip
