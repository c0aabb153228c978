"""Any python-can interface behind --bus: spec parsing, bitrate/FD/driver keywords, python-can's
own configuration (environment and config file), one-line errors for a missing driver, and a
short lock-step run end to end over udp_multicast (loopback) as two processes."""

from __future__ import annotations

import json
import random
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pandas as pd
import pytest
from can.interfaces import VALID_INTERFACES

from hil.can.bus import BusSpec, configured_bus, open_bus, parse_bus_kwarg, parse_bus_spec
from hil.cli import build_parser
from hil.commands._common import bus_from_args
from hil.errors import HilError
from hil.sim.offline import simulate
from tests.sims import base_config

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def no_can_config(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """No python-can configuration from this machine: an empty HOME, no CAN_* variables."""
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.chdir(tmp_path)
    return home


def _env(home: Path, **extra: str) -> dict[str, str]:
    import os

    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    return {**env, "HOME": str(home), **extra}


@pytest.mark.parametrize("interface", sorted(VALID_INTERFACES))
def test_every_python_can_interface_parses_as_interface_colon_channel(interface: str) -> None:
    bs = parse_bus_spec(f"{interface}:chan1")
    assert (bs.interface, bs.channel) == (interface, "chan1")
    assert str(bs) == f"{interface}:chan1"
    assert bs.bus_kwargs() == {"interface": interface, "channel": "chan1"}


def test_spec_forms_kept_and_new() -> None:
    # today's forms, exactly as before
    assert parse_bus_spec("socketcan:vcan0") == BusSpec("socketcan", "vcan0")
    assert parse_bus_spec("vcan0") == BusSpec("socketcan", "vcan0")
    assert parse_bus_spec("virtual:hil") == BusSpec("virtual", "hil")
    assert parse_bus_spec("virtual:1").bus_kwargs()["channel"] == "1"  # virtual keeps text
    # a channel may hold ':' (IPv6 multicast group); digits are an int for hardware drivers
    v6 = "ff15:7079:7468:6f6e:6465:6d6f:6d63:6173"
    assert parse_bus_spec(f"udp_multicast:{v6}").channel == v6
    assert parse_bus_spec("kvaser:0").bus_kwargs() == {"interface": "kvaser", "channel": 0}
    # a bare interface name leaves the channel to python-can's configuration / the driver
    assert parse_bus_spec("pcan") == BusSpec("pcan", None)
    assert parse_bus_spec("PCAN").bus_kwargs() == {"interface": "pcan"}
    with pytest.raises(HilError, match="is malformed"):
        parse_bus_spec("virtual")  # virtual and socketcan need their channel


def test_bitrate_fd_and_driver_keywords_go_to_python_can_and_to_child_processes() -> None:
    bs = parse_bus_spec("pcan:PCAN_USBBUS1", bitrate=500000, data_bitrate=2000000,
                        kwargs={"f_clock_mhz": 80})  # fmt: skip
    assert bs.fd is True  # a data bitrate implies CAN FD
    assert bs.bus_kwargs() == {"interface": "pcan", "channel": "PCAN_USBBUS1", "bitrate": 500000,
                               "fd": True, "data_bitrate": 2000000, "f_clock_mhz": 80}  # fmt: skip
    argv = bs.argv()
    assert argv == ["--bus", "pcan:PCAN_USBBUS1", "--bitrate", "500000", "--fd",
                    "--data-bitrate", "2000000", "--bus-kwarg", "f_clock_mhz=80"]  # fmt: skip
    # what a child `hil plant` / `hil vcu` parses back from that argv is the same bus
    for side in ("plant", "vcu"):
        args = build_parser().parse_args([side, *argv])
        assert bus_from_args(args) == bs
    assert parse_bus_kwarg("port=29536") == ("port", 29536)
    assert parse_bus_kwarg("host=127.0.0.1") == ("host", "127.0.0.1")
    assert parse_bus_kwarg("tcp_tune=true") == ("tcp_tune", True)
    with pytest.raises(HilError, match="expected KEY=VALUE"):
        parse_bus_kwarg("port")
    with pytest.raises(HilError, match="--bitrate"):
        parse_bus_kwarg("bitrate=500000")
    with pytest.raises(HilError, match="positive integer"):
        parse_bus_spec("pcan:PCAN_USBBUS1", bitrate=0)


def test_python_can_environment_and_config_file_name_the_bus(no_can_config: Path, monkeypatch) -> None:  # fmt: skip
    assert configured_bus() is None
    plant = build_parser().parse_args(["plant"])
    assert bus_from_args(plant) == BusSpec("socketcan", "vcan0")  # the command's default
    # the config file python-can reads on this OS (~/.canrc on Linux)
    (no_can_config / ".canrc").write_text(
        "[default]\ninterface = udp_multicast\nchannel = 239.1.2.3\nbitrate = 250000\nport = 45123\n"
    )
    assert configured_bus() == BusSpec("udp_multicast", "239.1.2.3", bitrate=250000)
    assert bus_from_args(build_parser().parse_args(["vcu"])) == BusSpec(
        "udp_multicast", "239.1.2.3", bitrate=250000
    )
    # the environment wins over the file, as in python-can
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    monkeypatch.setenv("CAN_BITRATE", "125000")
    assert configured_bus() == BusSpec("virtual", "from-env", bitrate=125000)
    # --bus on the command line wins over both; its options still apply
    args = build_parser().parse_args(["plant", "--bus", "virtual:cli", "--bitrate", "1000000"])
    assert bus_from_args(args) == BusSpec("virtual", "cli", bitrate=1000000)
    # and a bus named by the configuration opens (virtual: python-can's in-process bus)
    with open_bus(configured_bus()) as a, open_bus(configured_bus()) as b:
        a.send(can.Message(arbitration_id=0x123, data=b"\x05", is_extended_id=False))
        got = b.recv(timeout=1.0)
    assert got is not None and got.arbitration_id == 0x123 and bytes(got.data) == b"\x05"


def test_unknown_interface_in_python_can_config_is_one_line(no_can_config: Path, monkeypatch) -> None:  # fmt: skip
    monkeypatch.setenv("CAN_INTERFACE", "nosuchbus")
    with pytest.raises(HilError) as info:
        configured_bus()
    msg = str(info.value)
    assert "\n" not in msg and "python-can configuration" in msg and "nosuchbus" in msg


def _pcan_missing() -> bool:
    try:
        can.Bus(interface="pcan", channel="PCAN_USBBUS1").shutdown()
    except Exception:
        return True
    return False


@pytest.mark.parametrize("command", ["plant", "vcu", "run"])
def test_missing_driver_is_one_line_naming_the_interface(command: str, no_can_config: Path) -> None:
    if not _pcan_missing():
        pytest.skip("a PCAN adapter and its library are present here")
    r = subprocess.run([sys.executable, "-m", "hil.cli", command, "--bus", "pcan:PCAN_USBBUS1",
                        "--bitrate", "500000", "--cycle", "nedc", "--out", "out"],
                       capture_output=True, text=True, timeout=120, env=_env(no_can_config))  # fmt: skip
    assert r.returncode == 2, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(
        "error: cannot open bus pcan:PCAN_USBBUS1: python-can interface 'pcan'"
    )
    assert "pcanbasic" in lines[0] and "install the pcan driver" in lines[0]
    assert r.stdout == ""


def test_missing_driver_named_by_python_can_config_is_one_line(no_can_config: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "hil.cli", "plant", "--cycle", "nedc"],
                       capture_output=True, text=True, timeout=120,
                       env=_env(no_can_config, CAN_INTERFACE="kvaser", CAN_CHANNEL="0"))  # fmt: skip
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("error: cannot open bus kvaser:0: python-can interface 'kvaser'")


def test_driver_keywords_missing_and_replay_bus_errors_are_one_line() -> None:
    with pytest.raises(HilError) as info:
        open_bus("socketcand:can0")  # needs host and port
    msg = str(info.value)
    assert "\n" not in msg and "'socketcand'" in msg and "--bus-kwarg KEY=VALUE" in msg
    with pytest.raises(HilError) as info:
        open_bus(parse_bus_spec("gs_usb:0", bitrate=500000))
    msg = str(info.value)
    assert "\n" not in msg and "'gs_usb'" in msg and "gs_usb:0" in msg


# ---- udp_multicast, two processes ------------------------------------------------------------


def _udp_bus() -> tuple[str, int]:
    """A random group and port: on Linux a udp_multicast socket hears every group joined on its
    port on this host, so a separate port keeps this run apart from others running now."""
    group = f"239.{random.randint(1, 254)}.{random.randint(1, 254)}.{random.randint(1, 254)}"
    return group, random.randint(40000, 60000)


def _udp_reason(group: str, port: int) -> str | None:
    from hil.testing.buses import CaseBus, udp_multicast_reason

    spec = parse_bus_spec(f"udp_multicast:{group}", kwargs={"port": port})
    return udp_multicast_reason(CaseBus(spec))


def _segment(tmp_path: Path, seconds: float) -> Path:
    c = base_config("nedc").cycle()
    keep = c.time_s <= seconds
    path = tmp_path / f"nedc-{seconds:g}s.csv"
    pd.DataFrame({"time_s": c.time_s[keep], "speed_kmh": c.speed_kmh[keep]}).to_csv(
        path, index=False
    )
    return path


def test_hil_run_over_udp_multicast_two_processes_matches_offline(tmp_path: Path) -> None:
    group, port = _udp_bus()
    reason = _udp_reason(group, port)
    if reason:
        pytest.skip(reason)
    seg = _segment(tmp_path, 40)
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--bus", f"udp_multicast:{group}",
                        "--bus-kwarg", f"port={port}", "--cycle", str(seg), "--strategy", "even",
                        "--out", str(out)], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"udp_multicast:{group} (two processes, lockstep)" in r.stdout
    trace = pd.read_parquet(out / "trace.parquet")
    cfg = base_config("nedc").with_overrides({"cycle.name": str(seg), "strategy.name": "even"})
    exact = simulate(cfg, quantize=True).trace
    assert len(trace) == len(exact) == 400
    for col in exact.columns:
        if col != "vcu_compute_us":
            np.testing.assert_array_equal(trace[col].to_numpy(), exact[col].to_numpy(), err_msg=col)
    s = json.loads((out / "summary.json").read_text())
    assert s["plant_exit"] == 0 and s["vcu_exit"] == 0
    assert s["plant_rx_errors"] == 0 and s["vcu_rx_errors"] == 0 and s["plant_fallback_steps"] == 0
    assert s["vcu_steps"] == 400
    run = json.loads((out / "run.json").read_text())
    assert run["options"]["bus"] == f"udp_multicast:{group}"
    assert run["options"]["bus_options"] == ["--bus-kwarg", f"port={port}"]
    # the recording (a third socket on the group) holds every frame once: 10 plant frames and
    # 4 VCU frames per step answered (step 0 is re-sent every 0.2 s while the VCU starts, and
    # the VCU answers the ones after its start), and 3 END syncs
    ids = [f.arbitration_id for f in can.LogReader(str(out / "bus.log"))]
    steps_sent = ids.count(0x100) - 3
    assert steps_sent >= 400
    for fid in (0x110, 0x112, 0x201, 0x202, 0x211, 0x212, 0x301, 0x302, 0x311):
        assert ids.count(fid) == steps_sent, hex(fid)
    answered = ids.count(0x180)
    assert 400 <= answered <= steps_sent
    assert ids.count(0x181) == ids.count(0x190) == ids.count(0x191) == answered
