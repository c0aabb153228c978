"""hil.can.bus: spec parsing, python-can virtual buses, socketcan probes and vcan management."""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import time
import uuid

import can
import pytest

from hil.can import bus
from hil.can.bus import (
    BusSpec,
    kernel_has_can,
    open_bus,
    parse_bus_spec,
    socketcan_available,
    vcan_down,
    vcan_up,
)
from hil.can.codec import Encoder, Receiver, load_dbc
from hil.cli import build_parser
from hil.cli import main as cli_main
from hil.commands import vcan as vcan_command
from hil.errors import HilError

DB = load_dbc()
DRIVER = {"accel_pedal": 0.5, "brake_cmd": 0.125, "vehicle_speed_kmh": 100.0}


# ---- spec parsing -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("spec", "interface", "channel"),
    [
        ("socketcan:vcan0", "socketcan", "vcan0"),
        ("socketcan:can0", "socketcan", "can0"),
        ("SocketCAN:can1", "socketcan", "can1"),
        ("vcan0", "socketcan", "vcan0"),
        ("  vcan3 ", "socketcan", "vcan3"),
        ("can0", "socketcan", "can0"),
        ("virtual:hil", "virtual", "hil"),
        ("virtual:test-bus_2.a", "virtual", "test-bus_2.a"),
    ],
)
def test_parse_bus_spec(spec: str, interface: str, channel: str) -> None:
    parsed = parse_bus_spec(spec)
    assert parsed == BusSpec(interface, channel)
    assert str(parsed) == f"{interface}:{channel}"
    assert parse_bus_spec(parsed) is parsed


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ("pcann:PCAN_USBBUS1", "unknown interface 'pcann'"),  # any python-can one is known
        ("nosuchbus:0", "unknown interface 'nosuchbus'"),
        ("pcan:", "no channel after 'pcan:'"),
        ("eth0", "is malformed"),
        ("", "is empty"),
        ("socketcan:", "not a network interface name"),
        ("socketcan:a_name_far_too_long", "not a network interface name"),
        ("socketcan:vcan/0", "not a network interface name"),
        ("virtual:", "virtual channel"),
        ("virtual:a b", "virtual channel"),
    ],
)
def test_parse_bus_spec_errors_list_what_is_accepted(spec: str, match: str) -> None:
    with pytest.raises(HilError, match=match) as info:
        parse_bus_spec(spec)
    msg = str(info.value)
    assert "\n" not in msg
    assert "socketcan:<ifname>" in msg and "virtual:<name>" in msg and "vcan0" in msg


# ---- virtual bus --------------------------------------------------------------------------


def _channel() -> str:
    return f"virtual:test-{uuid.uuid4().hex[:12]}"


def test_virtual_buses_with_the_same_channel_share_traffic() -> None:
    spec = _channel()
    a, b, other = open_bus(spec), open_bus(spec), open_bus(_channel())
    try:
        enc, rx = Encoder(DB, node="DYNO"), Receiver(DB)
        for k in range(3):
            a.send(enc.encode("DYNO_Driver", DRIVER | {"vehicle_speed_kmh": 10.0 * k}))
        got = [b.recv(timeout=1.0) for _ in range(3)]
        assert all(m is not None for m in got)
        assert [rx.feed(m, 0.1 * k) for k, m in enumerate(got)] == ["DYNO_Driver"] * 3
        assert rx.values["vehicle_speed_kmh"] == pytest.approx(20.0)
        assert rx.values["brake_cmd"] == pytest.approx(0.125)
        assert rx.stats["DYNO_Driver"].accepted == 3
        assert other.recv(timeout=0.05) is None  # another channel name sees nothing
        assert a.recv(timeout=0.05) is None  # no own messages by default
    finally:
        for x in (a, b, other):
            x.shutdown()


def test_virtual_bus_receive_own_messages() -> None:
    spec = _channel()
    a = open_bus(spec, receive_own_messages=True)
    try:
        a.send(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))
        echo = a.recv(timeout=1.0)
        assert echo is not None and echo.arbitration_id == 0x123 and bytes(echo.data) == b"\x01\x02"
    finally:
        a.shutdown()


# ---- socketcan probes ---------------------------------------------------------------------


def test_socketcan_probes_never_raise() -> None:
    assert socketcan_available("no_such_if9") is False
    assert socketcan_available("bad/name") is False
    assert socketcan_available("") is False
    assert isinstance(kernel_has_can(), bool)
    if not kernel_has_can():  # this development machine: no AF_CAN at all
        assert socketcan_available() is False
        assert socketcan_available("vcan0") is False


def test_open_missing_socketcan_interface_is_a_clear_error() -> None:
    with pytest.raises(HilError) as info:
        open_bus("socketcan:nosuchcan7")
    msg = str(info.value)
    assert "\n" not in msg and "nosuchcan7" in msg
    if kernel_has_can():
        assert "not found: create it with `hil vcan up --name nosuchcan7` (needs root)" in msg
    else:
        assert "has no CAN support" in msg and platform.release() in msg


# ---- vcan up/down -------------------------------------------------------------------------


def test_vcan_up_on_this_kernel_is_a_clear_error() -> None:
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and iproute2 to reach the kernel check")
    name = "hiltest9"
    try:
        vcan_up(name)
    except HilError as exc:
        msg = str(exc)
        assert "\n" not in msg
        assert f"this kernel ({platform.release()}) has no vcan support" in msg
        assert "scripts/vcan-vm" in msg
    else:
        assert socketcan_available(name)
        assert vcan_down(name) is True
        pytest.skip("this kernel supports vcan (created and deleted hiltest9)")


def test_vcan_needs_root(monkeypatch: pytest.MonkeyPatch) -> None:
    if platform.system() != "Linux" or shutil.which("ip") is None:
        pytest.skip("Linux with iproute2 only")
    monkeypatch.setattr(bus.os, "geteuid", lambda: 1000)
    with pytest.raises(HilError, match=r"needs root: run `sudo hil vcan up`"):
        vcan_up("vcan0")


def test_vcan_name_checked_and_down_of_missing_is_a_no_op() -> None:
    with pytest.raises(HilError, match="--name 'bad/name'"):
        vcan_up("bad/name")
    with pytest.raises(HilError, match="--name ''"):
        vcan_down("")
    if platform.system() == "Linux" and shutil.which("ip"):
        assert vcan_down("nosuchvcan5") is False


def test_vcan_refuses_non_vcan_interfaces() -> None:
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and iproute2")
    with pytest.raises(HilError, match="--name lo: interface exists but is not a vcan"):
        vcan_down("lo")
    with pytest.raises(HilError, match="--name lo: interface exists but is not a vcan"):
        vcan_up("lo")


def _vcan_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hil")
    vcan_command.register(parser.add_subparsers(dest="command"))
    return parser


def test_cli_vcan(capsys: pytest.CaptureFixture[str]) -> None:
    parser = _vcan_parser()
    args = parser.parse_args(["vcan", "up"])
    assert (args.action, args.name) == ("up", "vcan0")
    with pytest.raises(HilError, match="--name 'bad/name'"):
        args.func(parser.parse_args(["vcan", "up", "--name", "bad/name"]))
    if platform.system() == "Linux" and shutil.which("ip"):
        assert args.func(parser.parse_args(["vcan", "down", "--name", "nosuchvcan5"])) == 0
        assert "nosuchvcan5 does not exist" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        parser.parse_args(["vcan", "sideways"])
    assert "invalid choice: 'sideways'" in capsys.readouterr().err
    assert build_parser().parse_args(["vcan", "down"]).func is vcan_command.run
    assert cli_main(["vcan", "up", "--name", "bad/name"]) == 2
    assert capsys.readouterr().err.startswith("error: --name 'bad/name'")


# ---- real SocketCAN (scripts/vcan-vm -- python -m pytest -m vcan) --------------------------


@pytest.fixture
def vcan_name(request: pytest.FixtureRequest) -> str:
    """The shared ``vcan_channel`` fixture of tests/conftest.py if present, else vcan0."""
    try:
        return str(request.getfixturevalue("vcan_channel"))
    except pytest.FixtureLookupError:
        if not socketcan_available("vcan0"):
            pytest.skip("no SocketCAN vcan0 here (run inside scripts/vcan-vm)")
        return "vcan0"


@pytest.mark.vcan
def test_encoded_frames_over_socketcan(vcan_name: str) -> None:
    spec = vcan_name if ":" in vcan_name else f"socketcan:{vcan_name}"
    tx, rxbus = open_bus(spec), open_bus(spec)
    try:
        enc = Encoder(DB, node="VCU")
        rx = Receiver(DB, messages=enc.message_names)
        while rxbus.recv(timeout=0.0) is not None:  # drain what others left
            pass
        values = {
            "em1_torque_cmd_nm": -120.25,
            "em2_torque_cmd_nm": 80.5,
            "torque_cmd_step": 65535,
            "hyd_brake_front_nm": 300.5,
            "hyd_brake_rear_nm": 150.0,
            "brake_cmd_step": 65535,
        }
        for _ in range(20):  # wraps the counter once
            tx.send(enc.encode("VCU_TorqueCmd", values))
            tx.send(enc.encode("VCU_BrakeCmd", values))
        accepted = []
        deadline = time.monotonic() + 5.0
        while len(accepted) < 40 and time.monotonic() < deadline:
            m = rxbus.recv(timeout=0.5)
            if m is not None:
                accepted.append(rx.feed(m, time.monotonic()))
        assert accepted.count("VCU_TorqueCmd") == 20 and accepted.count("VCU_BrakeCmd") == 20
        assert rx.stats.total_errors == 0
        assert rx.values["em1_torque_cmd_nm"] == pytest.approx(-120.25)
        assert rx.values["em2_torque_cmd_nm"] == pytest.approx(80.5)
        assert rx.values["hyd_brake_front_nm"] == 300.5
        assert rx.values["torque_cmd_step"] == 65535
        assert rx.values["vcu_torquecmd_counter"] == 19 % 16
    finally:
        tx.shutdown()
        rxbus.shutdown()
