"""Shared pytest configuration.

The first part is only about SocketCAN: tests marked ``vcan`` need a usable ``vcan0``. They are
skipped with the reason when it is missing, or fail with it when ``HIL_REQUIRE_VCAN=1`` (CI runs
them inside ``scripts/vcan-vm``, where a skip would hide that nothing ran).

Others may append their own fixtures below the vcan part. There is a ``pytest_runtest_setup`` hook
here: extend it rather than defining a second one.
"""

from __future__ import annotations

import functools
import os
import socket
import tempfile
from pathlib import Path

import pytest

VCAN_CHANNEL = "vcan0"
_HOW = "run ./scripts/test, or scripts/vcan-vm -- python -m pytest -m vcan"


@functools.cache
def vcan_unavailable_reason(channel: str = VCAN_CHANNEL) -> str | None:
    """None when a CAN_RAW socket can be bound to an up ``channel``, else why not."""
    if not hasattr(socket, "AF_CAN"):
        return f"this Python has no AF_CAN (SocketCAN is Linux only); {_HOW}"
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return f"the kernel refuses AF_CAN sockets ({exc.strerror}); {_HOW}"
    with sock:
        try:
            sock.bind((channel,))
        except OSError as exc:
            return (
                f"no usable {channel} ({exc.strerror}); as root: modprobe vcan && "
                f"ip link add dev {channel} type vcan && ip link set up {channel}"
            )
    try:
        up = int(Path(f"/sys/class/net/{channel}/flags").read_text(), 16) & 0x1
    except (OSError, ValueError):
        up = 1  # no sysfs: the bind above is the best check available
    if not up:
        return f"{channel} is down; as root: ip link set up {channel}"
    return None


def require_vcan(channel: str = VCAN_CHANNEL) -> None:
    """Skip (or fail, under HIL_REQUIRE_VCAN=1) the current test when ``channel`` is unusable."""
    reason = vcan_unavailable_reason(channel)
    if reason is None:
        return
    if os.environ.get("HIL_REQUIRE_VCAN", "").strip().lower() in ("1", "true", "yes"):
        pytest.fail(f"HIL_REQUIRE_VCAN=1 but {reason}", pytrace=False)
    pytest.skip(reason)


def pytest_runtest_setup(item: pytest.Item) -> None:
    if item.get_closest_marker("vcan") is not None:
        require_vcan()


@pytest.fixture
def vcan_channel() -> str:
    """The SocketCAN channel name ("vcan0"), after checking that it is usable."""
    require_vcan()
    return VCAN_CHANNEL


# ---- fixtures of other areas go below this line ----


# --- numba: one portable cache for the host and the VM -------------------------------------
# The VM's emulated CPU differs from the host's; with the generic CPU target, the kernels the
# host compiles are loaded from numba's cache inside scripts/vcan-vm instead of being recompiled
# there (minutes under TCG). Set before any test imports numba; children inherit it.
os.environ.setdefault("NUMBA_CPU_NAME", "generic")


# --- a private cache for the rerun native path (hil.rerun.native), not the user's ~/.cache ----
os.environ.setdefault("HIL_CACHE_DIR", tempfile.mkdtemp(prefix="hil-test-cache-"))
os.environ.pop("HIL_RERUN_NATIVE", None)  # the tests choose the path themselves
