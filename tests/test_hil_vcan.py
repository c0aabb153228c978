"""HIL over a real SocketCAN vcan0 (run inside scripts/vcan-vm where the host has no CAN):
two OS processes agree with the offline run, and can-utils' candump reads our bus."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pandas as pd
import pytest

from hil.can.codec import e2e_crc, load_dbc
from hil.sim.offline import energy_terms_kwh, simulate
from tests.sims import base_config

pytestmark = pytest.mark.vcan


def hil_run(out: Path, *args: str, timeout: float = 1500) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hil.cli", "run", "--bus", "socketcan:vcan0",
                           "--out", str(out), *args], capture_output=True, text=True, timeout=timeout)  # fmt: skip


def _segment(tmp_path: Path, cycle: str, seconds: int) -> str:
    """The first ``seconds`` of a built-in cycle (capped as configured) as a user CSV."""
    c = base_config(cycle).cycle()
    keep = c.time_s <= seconds
    path = tmp_path / f"{cycle}-{seconds}s.csv"
    pd.DataFrame({"time_s": c.time_s[keep], "speed_kmh": c.speed_kmh[keep]}).to_csv(
        path, index=False
    )
    return str(path)


# Under TCG emulation a lock-step step costs ~50 ms (the full NEDC takes ~10 min), so CI runs
# the first 150 s of NEDC (2.7 min in the VM); HIL_FULL_CYCLES=1 runs the whole cycles, and
# HIL_VCAN_EXTRA=1 adds WLTC (the same path on another cycle, 3 min there).
FULL = os.environ.get("HIL_FULL_CYCLES", "") == "1"


@pytest.mark.parametrize("cycle", ["nedc", pytest.param("wltc", marks=pytest.mark.vcan_extra)])
def test_lockstep_over_vcan_agrees_with_offline(vcan_channel, tmp_path, cycle: str) -> None:
    arg = cycle if FULL else _segment(tmp_path, cycle, 150)
    r = hil_run(tmp_path, "--cycle", arg, "--strategy", "anlpso", "--seed", "0", "--record", "none",
                timeout=3000)  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    assert "two processes" in r.stdout
    trace = pd.read_parquet(tmp_path / "trace.parquet")
    cfg = base_config(cycle).with_overrides({"cycle.name": arg})
    exact = simulate(cfg, quantize=True).trace
    assert len(trace) == len(exact)
    for col in exact.columns:
        if col != "vcu_compute_us":
            np.testing.assert_array_equal(trace[col].to_numpy(), exact[col].to_numpy(), err_msg=col)
    off = simulate(cfg).trace
    e_h, e_o = energy_terms_kwh(trace, 0.1), energy_terms_kwh(off, 0.1)
    assert e_h["battery"] == pytest.approx(e_o["battery"], rel=1e-3)
    # Motor loss is a small difference of large powers: on a 150 s segment one regen-threshold
    # step flipped by quantisation weighs ~0.1 % (full cycles: < 0.01 %).
    assert e_h["motor_loss"] == pytest.approx(e_o["motor_loss"], rel=5e-3)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["plant_rx_errors"] == 0 and s["vcu_rx_errors"] == 0
    print(f"{cycle}: HIL over vcan0, {len(trace)} steps, {s['x_real_time']:.2f} x real time")


# can-utils' candump against our frames is in CI through tests/test_vcan_vm.py and
# tests/test_recording.py (seconds each); this one records a whole HIL run (2.4 min in the VM).
@pytest.mark.vcan_extra
def test_candump_records_a_hil_run_that_our_dbc_decodes(vcan_channel, tmp_path) -> None:
    cyc = tmp_path / "short.csv"
    pd.DataFrame({"time_s": np.arange(41), "speed_kmh": np.r_[np.linspace(0, 30, 21), np.linspace(30, 0, 20)]}
                 ).to_csv(cyc, index=False)  # fmt: skip
    log = tmp_path / "candump.log"
    with open(log, "w") as fh:
        dump = subprocess.Popen(["candump", "-L", vcan_channel], stdout=fh)
        time.sleep(0.5)
        r = hil_run(tmp_path / "run", "--cycle", str(cyc), "--record", "log", timeout=600)
        time.sleep(0.5)
        dump.send_signal(signal.SIGINT)
        dump.wait(timeout=10)
    assert r.returncode == 0, r.stdout + r.stderr
    db = load_dbc()
    frames = list(can.LogReader(str(log)))
    n_steps = 400
    assert len(frames) >= n_steps * 14  # 10 plant + 4 VCU frames per step
    last: dict[int, int] = {}
    for msg in frames:
        m = db.get_message_by_frame_id(msg.arbitration_id)
        values = m.decode(msg.data)
        prefix = m.name.lower()
        assert values[f"{prefix}_crc"] == e2e_crc(msg.arbitration_id, bytes(msg.data))
        ctr = values[f"{prefix}_counter"]
        if msg.arbitration_id in last:
            assert ctr == (last[msg.arbitration_id] + 1) % 16, m.name
        last[msg.arbitration_id] = ctr
    # Our own recording of the same run holds the same frames.
    ours = list(can.LogReader(str(tmp_path / "run" / "bus.log")))
    assert [(f.arbitration_id, bytes(f.data)) for f in ours] == [
        (f.arbitration_id, bytes(f.data)) for f in frames
    ]
