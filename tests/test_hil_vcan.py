"""HIL over a real SocketCAN vcan0 (run inside scripts/vcan-vm where the host has no CAN):
two OS processes agree with the offline run, and can-utils' candump reads our bus."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pandas as pd
import pytest

from hil.codec import e2e_crc, load_dbc
from hil.offline import energy_terms_kwh, simulate
from tests.sims import base_config

pytestmark = pytest.mark.vcan


def hil_run(out: Path, *args: str, timeout: float = 1500) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hil.cli", "run", "--bus", "socketcan:vcan0",
                           "--out", str(out), *args], capture_output=True, text=True, timeout=timeout)  # fmt: skip


@pytest.mark.parametrize("cycle", ["nedc", "wltc"])
def test_lockstep_over_vcan_agrees_with_offline(vcan_channel, tmp_path, cycle: str) -> None:
    r = hil_run(
        tmp_path, "--cycle", cycle, "--strategy", "anlpso", "--seed", "0", "--record", "none"
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "two processes" in r.stdout
    trace = pd.read_parquet(tmp_path / "trace.parquet")
    cfg = base_config(cycle)
    exact = simulate(cfg, quantize=True).trace
    for col in ("alpha", "em1_torque_nm", "em2_torque_nm", "mode", "soc", "battery_power_kw"):
        np.testing.assert_array_equal(trace[col].to_numpy(), exact[col].to_numpy(), err_msg=col)
    off = simulate(cfg).trace
    e_h, e_o = energy_terms_kwh(trace, 0.1), energy_terms_kwh(off, 0.1)
    assert e_h["battery"] == pytest.approx(e_o["battery"], rel=1e-3)
    assert e_h["motor_loss"] == pytest.approx(e_o["motor_loss"], rel=1e-3)
    print(f"{cycle}: HIL over vcan0 {r.stdout.split('x_real_time')[-1].split()[0]} x real time")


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
