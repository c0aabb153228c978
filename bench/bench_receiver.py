"""Receiver cost per message: feed (E2E check and decode) and tick (the E2E state machine).

python bench/bench_receiver.py    # best of 3 over 20,000 DYNO_Driver frames
"""

from __future__ import annotations

import time

from hil.can.codec import Encoder, Receiver, load_dbc

N = 20_000


def main() -> None:
    db = load_dbc()
    enc = Encoder(db)
    values = {"accel_pedal": 0.2, "brake_cmd": 0.0, "vehicle_speed_kmh": 40.0}
    frames = [enc.encode("DYNO_Driver", values) for _ in range(N)]
    feed_us = tick_us = float("inf")
    for _ in range(3):
        rx = Receiver(db, messages=["DYNO_Driver"])
        t0 = time.perf_counter()
        for k, msg in enumerate(frames):
            rx.feed(msg, k * 0.1)
        feed_us = min(feed_us, (time.perf_counter() - t0) / N * 1e6)
        t0 = time.perf_counter()
        for k in range(N):
            rx.tick(k * 0.1)
        tick_us = min(tick_us, (time.perf_counter() - t0) / N * 1e6)
    print("| per message | us |\n|---|---:|")
    print(f"| Receiver.feed | {feed_us:.2f} |\n| Receiver.tick | {tick_us:.2f} |")


if __name__ == "__main__":
    main()
