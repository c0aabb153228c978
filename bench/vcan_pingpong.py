"""Round-trip latency over SocketCAN vcan0: one socket pings, an echo thread on another answers.

Meant for a kernel with CAN, e.g. ``scripts/vcan-vm -- python bench/vcan_pingpong.py``.
``--raw`` uses plain AF_CAN sockets (no python-can import, which takes ~1 min under TCG).
"""

from __future__ import annotations

import argparse
import socket
import statistics
import struct
import threading
import time

PING_ID, PONG_ID = 0x0A1, 0x0A2
FRAME = struct.Struct("=IB3x8s")  # struct can_frame: can_id, len, pad, data


class RawBus:
    def __init__(self, channel: str, rx_id: int):
        self.sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        self.sock.setsockopt(
            socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, struct.pack("=II", rx_id, 0x7FF)
        )
        self.sock.bind((channel,))

    def send(self, can_id: int, data: bytes) -> None:
        self.sock.send(FRAME.pack(can_id, len(data), data.ljust(8, b"\0")))

    def recv(self, timeout: float) -> bytes | None:
        self.sock.settimeout(timeout)
        try:
            _, length, data = FRAME.unpack(self.sock.recv(FRAME.size))
        except TimeoutError:
            return None
        return data[:length]

    def close(self) -> None:
        self.sock.close()


class PythonCanBus:
    def __init__(self, channel: str, rx_id: int):
        import can

        self.can = can
        self.bus = can.Bus(
            interface="socketcan",
            channel=channel,
            can_filters=[{"can_id": rx_id, "can_mask": 0x7FF, "extended": False}],
        )

    def send(self, can_id: int, data: bytes) -> None:
        self.bus.send(self.can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    def recv(self, timeout: float) -> bytes | None:
        msg = self.bus.recv(timeout)
        return None if msg is None else bytes(msg.data)

    def close(self) -> None:
        self.bus.shutdown()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--channel", default="vcan0")
    parser.add_argument("-n", "--count", type=int, default=1000, help="round trips (default 1000)")
    parser.add_argument("--raw", action="store_true", help="plain AF_CAN sockets, no python-can")
    args = parser.parse_args()
    kind = RawBus if args.raw else PythonCanBus
    pinger, echoer = kind(args.channel, PONG_ID), kind(args.channel, PING_ID)
    stop = threading.Event()

    def echo() -> None:
        while not stop.is_set():
            data = echoer.recv(0.1)
            if data is not None:
                echoer.send(PONG_ID, data)

    thread = threading.Thread(target=echo, daemon=True)
    thread.start()
    rtts = []
    try:
        for i in range(args.count + 20):
            payload = struct.pack("<Q", i)
            t0 = time.perf_counter()
            pinger.send(PING_ID, payload)
            reply = pinger.recv(2.0)
            rtt = time.perf_counter() - t0
            if reply != payload:
                raise SystemExit(f"round trip {i}: got {reply!r}, sent {payload!r}")
            if i >= 20:
                rtts.append(rtt)
    finally:
        stop.set()
        thread.join(1)
        pinger.close()
        echoer.close()
    p99 = statistics.quantiles(rtts, n=100)[98]
    print(
        f"{args.channel} round trip ({'raw AF_CAN' if args.raw else 'python-can'}, {len(rtts)}): "
        f"median {statistics.median(rtts) * 1e3:.3f} ms, p99 {p99 * 1e3:.3f} ms, "
        f"min {min(rtts) * 1e3:.3f} ms, max {max(rtts) * 1e3:.3f} ms"
    )


if __name__ == "__main__":
    main()
