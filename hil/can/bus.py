"""CAN bus set-up through python-can from one spec string, and vcan management via ``ip link``.

Specs: ``socketcan:<ifname>`` (e.g. ``socketcan:vcan0``, ``socketcan:can0``), a bare CAN interface
name such as ``vcan0`` (socketcan), or ``virtual:<name>`` (python-can's in-process bus: buses with
the same channel name in one process see each other's frames; nothing leaves the process).
"""

from __future__ import annotations

import os
import platform
import re
import shutil
import socket
import subprocess
from dataclasses import dataclass
from pathlib import Path

import can

from hil.errors import HilError

#: How the two sides keep time: ``lockstep`` (the plant is the time master, the VCU steps on
#: DYNO_Sync) or ``realtime`` (each side on its own monotonic deadlines).
CLOCKS = ("lockstep", "realtime")

__all__ = [
    "BusSpec",
    "kernel_has_can",
    "open_bus",
    "parse_bus_spec",
    "socketcan_available",
    "vcan_down",
    "vcan_up",
]

INTERFACES = ("socketcan", "virtual")
ACCEPTED = "socketcan:<ifname> (e.g. socketcan:vcan0), virtual:<name>, or a bare name like vcan0"
VM_HINT = "run the vcan tests inside scripts/vcan-vm"

# Linux interface names: at most 15 characters, no '/', ':' or whitespace.
_IFNAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]{0,14}$")
_BARE_CAN = re.compile(r"^(v|vx|sl)?can\d+$")
_VIRTUAL = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")


@dataclass(frozen=True, slots=True)
class BusSpec:
    """A parsed bus spec: python-can interface name and channel."""

    interface: str  # "socketcan" or "virtual"
    channel: str

    def __str__(self) -> str:
        return f"{self.interface}:{self.channel}"


def parse_bus_spec(spec: str | BusSpec) -> BusSpec:
    """Parse ``socketcan:vcan0``, ``virtual:test`` or a bare ``vcan0``; HilError otherwise."""
    if isinstance(spec, BusSpec):
        return spec
    if not isinstance(spec, str) or not spec.strip():
        raise HilError(f"bus spec {spec!r} is empty: expected {ACCEPTED}")
    text = spec.strip()
    if ":" not in text:
        if _BARE_CAN.match(text):
            return BusSpec("socketcan", text)
        raise HilError(f"bus spec {spec!r} is malformed: expected {ACCEPTED}")
    kind, _, channel = text.partition(":")
    kind = kind.strip().lower()
    channel = channel.strip()
    if kind not in INTERFACES:
        raise HilError(f"bus spec {spec!r}: unknown interface {kind!r}, expected {ACCEPTED}")
    if kind == "socketcan" and not _IFNAME.match(channel):
        raise HilError(
            f"bus spec {spec!r}: {channel!r} is not a network interface name "
            f"(1-15 characters, letters, digits, '_', '.', '-'), expected {ACCEPTED}"
        )
    if kind == "virtual" and not _VIRTUAL.match(channel):
        raise HilError(
            f"bus spec {spec!r}: virtual channel {channel!r} must be 1-64 letters, digits, "
            f"'_', '.', '-', expected {ACCEPTED}"
        )
    return BusSpec(kind, channel)


def kernel_has_can() -> bool:
    """True if this kernel lets us open an AF_CAN raw socket (CAN support loaded)."""
    af_can = getattr(socket, "AF_CAN", None)
    if af_can is None:
        return False
    try:
        s = socket.socket(af_can, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError:
        return False
    s.close()
    return True


def socketcan_available(channel: str = "vcan0") -> bool:
    """True if an AF_CAN socket opens and binds to CAN interface ``channel``; never raises."""
    af_can = getattr(socket, "AF_CAN", None)
    if af_can is None or not _IFNAME.match(channel or ""):
        return False
    try:
        s = socket.socket(af_can, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError:
        return False
    try:
        s.bind((channel,))
    except OSError:
        return False
    finally:
        s.close()
    return True


def _interface_exists(name: str) -> bool:
    return Path("/sys/class/net", name).exists()


def open_bus(spec: str | BusSpec, *, receive_own_messages: bool = False) -> can.BusABC:
    """Open the bus of ``spec`` with python-can; HilError if the interface is missing."""
    bs = parse_bus_spec(spec)
    if bs.interface == "socketcan":
        if not kernel_has_can():
            raise HilError(
                f"socketcan interface {bs.channel} unavailable: this kernel "
                f"({platform.release()}) has no CAN support (AF_CAN); {VM_HINT} "
                f"or use virtual:<name>"
            )
        if not socketcan_available(bs.channel):
            if _interface_exists(bs.channel):
                raise HilError(
                    f"socketcan interface {bs.channel} exists but is not a usable CAN "
                    f"interface (bind failed): check `ip link show {bs.channel}`"
                )
            raise HilError(
                f"socketcan interface {bs.channel} not found: create it with "
                f"`hil vcan up --name {bs.channel}` (needs root)"
            )
    try:
        return can.Bus(
            interface=bs.interface,
            channel=bs.channel,
            receive_own_messages=receive_own_messages,
        )
    except (OSError, can.CanError, ValueError) as exc:
        raise HilError(f"cannot open bus {bs}: {exc}") from None


# --------------------------------------------------------------------------------------------
# vcan management


def _check_vcan_name(name: str) -> None:
    if not _IFNAME.match(name or ""):
        raise HilError(
            f"--name {name!r} is not a network interface name (1-15 characters, letters, digits, "
            "'_', '.', '-'), expected e.g. vcan0"
        )


def _run(cmd: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, capture_output=True, text=True, check=False)


def _first_line(proc: subprocess.CompletedProcess[str]) -> str:
    text = (proc.stderr or proc.stdout or "").strip()
    return text.splitlines()[-1] if text else f"exit code {proc.returncode}"


def _need_ip() -> str:
    if platform.system() != "Linux":
        raise HilError(f"vcan needs Linux SocketCAN; this is {platform.system()}: {VM_HINT}")
    ip = shutil.which("ip")
    if ip is None:
        raise HilError("vcan needs the `ip` command (Debian package iproute2), not found on PATH")
    return ip


def _need_root(action: str) -> None:
    if os.geteuid() != 0:
        raise HilError(f"hil vcan {action} needs root: run `sudo hil vcan {action}`")


def _no_vcan_support(detail: str) -> HilError:
    return HilError(
        f"this kernel ({platform.release()}) has no vcan support ({detail}): "
        f"SocketCAN cannot be used on this machine; {VM_HINT} or use virtual:<name>"
    )


def _require_vcan(ip: str, name: str) -> None:
    proc = _run([ip, "-details", "link", "show", name])
    if proc.returncode != 0 or "vcan" not in proc.stdout.split():
        raise HilError(f"--name {name}: interface exists but is not a vcan interface")


def vcan_up(name: str = "vcan0") -> None:
    """Create (modprobe vcan; ``ip link add``) and bring up virtual CAN interface ``name``."""
    _check_vcan_name(name)
    ip = _need_ip()
    _need_root("up")
    if not _interface_exists(name):
        if not Path("/sys/module/vcan").exists():
            modprobe = shutil.which("modprobe")
            if modprobe is None:
                raise _no_vcan_support("module vcan not loaded and no modprobe on PATH")
            proc = _run([modprobe, "vcan"])
            if proc.returncode != 0:
                raise _no_vcan_support(f"modprobe vcan: {_first_line(proc)}")
        proc = _run([ip, "link", "add", "dev", name, "type", "vcan"])
        if proc.returncode != 0:
            detail = _first_line(proc)
            if "Unknown device type" in detail or "not supported" in detail.lower():
                raise _no_vcan_support(f"ip link add: {detail}")
            raise HilError(f"`ip link add dev {name} type vcan` failed: {detail}")
    else:
        _require_vcan(ip, name)
    proc = _run([ip, "link", "set", "up", name])
    if proc.returncode != 0:
        raise HilError(f"`ip link set up {name}` failed: {_first_line(proc)}")


def vcan_down(name: str = "vcan0") -> bool:
    """Delete virtual CAN interface ``name``; False if it did not exist (nothing done)."""
    _check_vcan_name(name)
    ip = _need_ip()
    if not _interface_exists(name):
        return False
    _need_root("down")
    _require_vcan(ip, name)
    proc = _run([ip, "link", "delete", name, "type", "vcan"])
    if proc.returncode != 0:
        raise HilError(f"`ip link delete {name} type vcan` failed: {_first_line(proc)}")
    return True
