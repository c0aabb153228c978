"""The SocketCAN path is real: python-can over vcan0, and can-utils' candump agreeing with it.

The ``vcan`` tests need a kernel with CAN (``./scripts/test`` runs them inside ``scripts/vcan-vm``
when the host has none). The others check ``scripts/vcan-vm`` itself without booting a VM.
"""

from __future__ import annotations

import os
import shutil
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

REPO = Path(__file__).resolve().parents[1]
VCAN_VM = REPO / "scripts" / "vcan-vm"

PING_ID, PONG_ID = 0x0A1, 0x0A2
READY_ID, END_ID = 0x7FF, 0x7FE  # candump sync frames, standard ids not used by the test frames
# Generous: under qemu's TCG Python is ~15-40x slower than on the host (median seen: 2.5-9.5 ms,
# the upper end with the 2-core host saturated by other VMs). HIL_VCAN_RTT_MAX_MS overrides it.
RTT_BOUND_S = float(os.environ.get("HIL_VCAN_RTT_MAX_MS", "20")) / 1e3


def _std_filter(can_id: int) -> list[dict]:
    return [{"can_id": can_id, "can_mask": 0x7FF, "extended": False}]


def _fd_capable(channel: str) -> bool:
    try:
        return int(Path(f"/sys/class/net/{channel}/mtu").read_text()) >= 72
    except (OSError, ValueError):
        return False


@pytest.fixture
def bus_pair(vcan_channel):
    a = can.Bus(interface="socketcan", channel=vcan_channel)
    b = can.Bus(interface="socketcan", channel=vcan_channel)
    try:
        yield a, b
    finally:
        a.shutdown()
        b.shutdown()


@pytest.mark.vcan
def test_ping_pong_round_trip(bus_pair, capsys):
    a, b = bus_pair
    a.set_filters(_std_filter(PONG_ID))
    b.set_filters(_std_filter(PING_ID))
    stop = threading.Event()

    def echo() -> None:
        while not stop.is_set():
            ping = b.recv(timeout=0.1)
            if ping is not None:
                b.send(can.Message(arbitration_id=PONG_ID, data=ping.data, is_extended_id=False))

    responder = threading.Thread(target=echo, daemon=True)
    responder.start()
    rtts = []
    try:
        for i in range(220):
            payload = i.to_bytes(2, "little") + bytes(range(6))
            t0 = time.perf_counter()
            a.send(can.Message(arbitration_id=PING_ID, data=payload, is_extended_id=False))
            pong = a.recv(timeout=2.0)
            rtt = time.perf_counter() - t0
            assert pong is not None, f"no pong for ping {i} within 2 s"
            assert pong.arbitration_id == PONG_ID
            assert bytes(pong.data) == payload, f"pong {i} carries {bytes(pong.data).hex()}"
            if i >= 20:  # the first exchanges warm up caches and the thread switch path
                rtts.append(rtt)
    finally:
        stop.set()
        responder.join(timeout=5)
    median = statistics.median(rtts)
    p99 = statistics.quantiles(rtts, n=100)[98]
    with capsys.disabled():
        print(
            f"\nvcan0 ping-pong over python-can: median {median * 1e3:.3f} ms, "
            f"p99 {p99 * 1e3:.3f} ms, max {max(rtts) * 1e3:.3f} ms ({len(rtts)} round trips)"
        )
    assert median < RTT_BOUND_S, f"median round trip {median * 1e3:.2f} ms"


def _wait_for(predicate, timeout: float, poke=None) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if poke is not None:
            poke()
        if predicate():
            return True
        time.sleep(0.05)
    return predicate()


@pytest.mark.vcan
def test_candump_records_python_can_frames(vcan_channel, tmp_path):
    candump = shutil.which("candump")
    if candump is None:
        reason = "candump not found: apt-get install can-utils"
        if os.environ.get("HIL_REQUIRE_VCAN") == "1":
            pytest.fail(reason, pytrace=False)
        pytest.skip(reason)
    fd = _fd_capable(vcan_channel)
    sent = [
        can.Message(
            arbitration_id=0x123, data=bytes.fromhex("0011223344556677"), is_extended_id=False
        ),
        can.Message(arbitration_id=0x1ABCDEF0, data=b"\x01\x02\x03", is_extended_id=True),
        can.Message(arbitration_id=0x000, data=b"", is_extended_id=False),
        can.Message(arbitration_id=0x456, is_remote_frame=True, dlc=4, is_extended_id=False),
        can.Message(arbitration_id=0x457, is_remote_frame=True, dlc=0, is_extended_id=False),
        can.Message(arbitration_id=0x1FFFFFFF, data=b"\xff" * 8, is_extended_id=True),
    ]
    if fd:
        sent.append(
            can.Message(
                arbitration_id=0x321,
                data=bytes(range(12)),
                is_fd=True,
                bitrate_switch=True,
                is_extended_id=False,
            )  # fmt: skip
        )
    log = tmp_path / "candump.log"

    def logged(can_id: int) -> bool:
        return f" {vcan_channel} {can_id:03X}#".encode() in log.read_bytes()

    with open(log, "wb") as out:
        proc = subprocess.Popen([candump, "-L", vcan_channel], stdout=out, stderr=subprocess.PIPE)
    try:
        with can.Bus(interface="socketcan", channel=vcan_channel, fd=fd) as bus:
            # candump gives no sign of being ready: repeat a sync frame until it shows up
            ready = can.Message(arbitration_id=READY_ID, data=b"\x00", is_extended_id=False)
            assert _wait_for(lambda: logged(READY_ID), 60, poke=lambda: bus.send(ready)), (
                "candump recorded nothing within 60 s"
            )
            t_before = time.time()
            for msg in sent:
                bus.send(msg)
            bus.send(can.Message(arbitration_id=END_ID, data=b"\x00", is_extended_id=False))
            assert _wait_for(lambda: logged(END_ID), 30), "candump missed the end frame"
            t_after = time.time()
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=10)
    assert proc.returncode in (0, -15), f"candump failed: {err.decode(errors='replace')}"

    records = [
        m
        for m in can.CanutilsLogReader(log)
        if m.is_extended_id or m.arbitration_id not in (READY_ID, END_ID)
    ]
    assert len(records) == len(sent), log.read_text()
    for want, got in zip(sent, records, strict=True):
        where = f"{want} vs {got}"
        assert got.channel == vcan_channel, where
        assert got.arbitration_id == want.arbitration_id, where
        assert got.is_extended_id == want.is_extended_id, where
        assert got.is_remote_frame == want.is_remote_frame, where
        assert got.is_error_frame is False, where
        assert got.is_fd == want.is_fd, where
        assert got.bitrate_switch == want.bitrate_switch, where
        assert got.error_state_indicator is False, where
        assert got.dlc == want.dlc, where
        if not want.is_remote_frame:
            assert bytes(got.data) == bytes(want.data), where
        assert t_before - 1.0 <= got.timestamp <= t_after + 1.0, where


# ---- scripts/vcan-vm itself, on the host (no VM boot) ----


def _vcan_vm(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(VCAN_VM), *args], capture_output=True, text=True, timeout=60, env=env
    )


def test_vcan_vm_help():
    done = _vcan_vm("--help")
    assert done.returncode == 0, done.stderr
    assert "usage: scripts/vcan-vm" in done.stdout
    assert "-- CMD" in done.stdout
    assert "exit status" in done.stdout


@pytest.mark.parametrize(
    ("args", "status", "message"),
    [
        (["--"], 2, "missing command after '--'"),
        ([], 2, "missing '--' before the command"),
        (["--", "no-such-command-for-vcan-vm"], 127, "command not found: no-such-command"),
    ],
)
def test_vcan_vm_reports_missing_command(args, status, message):
    done = _vcan_vm(*args)
    assert done.returncode == status, done.stderr
    assert message in done.stderr
    assert done.stderr.strip().splitlines()[-1].startswith(("scripts/vcan-vm: ", "vcan-vm: "))


def test_vcan_vm_names_the_package_when_qemu_is_missing(tmp_path):
    # run through this interpreter so an empty PATH hides qemu but not python
    env = {**os.environ, "PATH": str(tmp_path)}
    done = subprocess.run(
        [sys.executable, str(VCAN_VM), "--", "/bin/true"],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert done.returncode == 125, done.stderr
    assert done.stderr.strip() == (
        "vcan-vm: qemu-system-x86_64 not found: apt-get install qemu-system-x86"
    )
