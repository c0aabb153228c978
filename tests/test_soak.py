"""Long (soak) runs: a cycle repeated with ``cycle.repeat``, the trace streamed to Parquet in row
groups with the summary folded in part by part, so memory stays bounded however long the run."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from hil.errors import HilError
from hil.sim.config import load_config
from hil.sim.offline import TRACE_CHUNK_STEPS, simulate, summarize
from tests.sims import base_config, run

#: figures that depend on wall-clock timing, not on the model
TIMING_KEYS = ("wall_s", "vcu_compute_median_us", "vcu_compute_p99_us", "compute_s_per_sim_s")


def _rss_mb() -> float:
    """This process's resident set now (Linux /proc), in MB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise AssertionError("no VmRSS in /proc/self/status")


def test_cycle_repeat_drives_the_cycle_back_to_back() -> None:
    one = base_config("nedc").cycle()
    cfg = load_config(overrides={"cycle.repeat": 3})
    three = cfg.cycle()
    assert cfg.cycle_repeat == 3 and three.name == f"{one.name}x3"
    assert three.duration_s == 3 * one.duration_s == 3 * 1179.0
    assert len(three.time_s) == 3 * len(one.time_s) - 2
    assert three.distance_km == pytest.approx(3 * one.distance_km, rel=1e-12)
    np.testing.assert_array_equal(three.speed_kmh[len(one.time_s) - 1 :][: len(one.time_s)],
                                  one.speed_kmh)  # fmt: skip
    assert np.all(np.diff(three.time_s) > 0)
    assert load_config().cycle().name == one.name  # default: once
    for bad in (0, -2, 1.5, True, "x"):
        with pytest.raises(HilError, match="cycle.repeat: expected an integer >= 1"):
            load_config(overrides={"cycle.repeat": bad})
    with pytest.raises(HilError, match="unknown config key 'cycle.repeats'"):
        load_config(overrides={"cycle.repeats": 2})


def test_streamed_trace_and_summary_equal_the_in_memory_run(tmp_path: Path) -> None:
    ref = run("nedc", "anlpso")
    cfg = base_config("nedc")
    path = tmp_path / "trace.parquet"
    r = simulate(cfg, trace_path=path, stream_steps=0, chunk_steps=997)  # 12 row groups
    assert r.trace is None and r.trace_path == path
    assert not path.with_name("trace.parquet.part").exists()
    meta = pq.ParquetFile(path).metadata
    assert meta.num_rows == 11790 and meta.num_row_groups == 12
    back = r.load_trace()
    assert list(back.columns) == list(ref.trace.columns)
    assert list(back.dtypes) == list(ref.trace.dtypes)
    for col in ref.trace.columns:
        if col != "vcu_compute_us":
            np.testing.assert_array_equal(back[col].to_numpy(), ref.trace[col].to_numpy(), col)
    # the summary folded in part by part: the same as summarize() over the whole trace
    whole = summarize(back, cfg, cfg.cycle(), "anlpso", 0.0)
    assert r.summary.keys() == whole.keys()
    for key, value in whole.items():
        if key in TIMING_KEYS:
            continue
        if isinstance(value, float):
            assert r.summary[key] == pytest.approx(value, rel=1e-12, abs=1e-12), key
        else:
            assert r.summary[key] == value, key
    # windows that span row groups count once: torque-limited steps, switches
    assert r.summary["torque_limited_s"] == ref.summary["torque_limited_s"]
    assert r.summary["single_dual_switches"] == ref.summary["single_dual_switches"] > 0
    # below the threshold a trace_path run keeps the trace in memory and writes it too
    small = simulate(base_config("nedc").with_overrides({"strategy.name": "even"}),
                     trace_path=tmp_path / "small.parquet")  # fmt: skip
    assert small.trace is not None and len(pd.read_parquet(small.trace_path)) == 11790


@pytest.mark.slow
def test_soak_run_of_300k_steps_keeps_memory_bounded(tmp_path: Path) -> None:
    # 306 540 steps, 8.5 h and 274 km of driving: a pack of 1000 Ah (115 kWh) keeps the SOC
    # above SOC_l, so every copy of the cycle is driven in full
    cfg = load_config(overrides={"cycle.repeat": 26, "strategy.name": "even",
                                 "battery.capacity_ah": 1000.0})  # fmt: skip
    n = 26 * 11790
    rss: dict[int, float] = {}

    def sample(k: int, rec, out) -> None:
        if k % 10_000 == 0 or k == n - 1:
            rss[k] = _rss_mb()

    path = tmp_path / "soak.parquet"
    t0 = time.monotonic()
    r = simulate(cfg, trace_path=path, on_step=sample)
    wall = time.monotonic() - t0
    # from after the first row group (the buffers are all there) to the last step
    early = rss[2 * TRACE_CHUNK_STEPS]
    growth = max(rss.values()) - early
    print(f"soak: {n} steps in {wall:.1f} s, RSS {early:.0f} MB at step {2 * TRACE_CHUNK_STEPS}, "
          f"max {max(rss.values()):.0f} MB, end {rss[n - 1]:.0f} MB (growth {growth:.1f} MB)")  # fmt: skip
    assert growth < 100.0
    assert wall < 180.0
    assert r.trace is None and r.summary["duration_s"] == pytest.approx(n * 0.1)
    # the trace reads back whole
    f = pq.ParquetFile(path)
    assert f.metadata.num_rows == n
    assert f.metadata.num_row_groups == -(-n // TRACE_CHUNK_STEPS)
    t = f.read(columns=["time_s"]).column(0).to_numpy()
    np.testing.assert_allclose(np.diff(t), 0.1, atol=1e-6)
    assert t[0] == pytest.approx(0.1) and t[-1] == pytest.approx(n * 0.1)
    first = f.read_row_group(0).to_pandas()
    one = simulate(load_config(overrides={"strategy.name": "even", "battery.capacity_ah": 1000.0}))
    ref = one.trace  # the first copy of the cycle is the single-cycle run
    for col in ("speed_kmh", "soc", "em1_torque_nm", "battery_power_kw", "distance_m"):
        np.testing.assert_array_equal(first[col].to_numpy(), ref[col].to_numpy()[: len(first)], col)
    last = f.read_row_group(f.metadata.num_row_groups - 1).to_pandas().iloc[-1]
    assert last["soc"] == r.summary["soc_end"]
    assert last["distance_m"] / 1000.0 == r.summary["distance_km"]
    assert r.summary["distance_km"] == pytest.approx(26 * one.summary["distance_km"], rel=1e-4)
    assert r.summary["consumption_kwh_per_100km"] == pytest.approx(
        one.summary["consumption_kwh_per_100km"], rel=0.02
    )
    assert r.summary["soc_end"] > cfg.vcu.soc_low
