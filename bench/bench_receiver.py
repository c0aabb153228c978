"""Receiver cost per message: feed (E2E check and decode) and tick (the E2E state machine).

python bench/bench_receiver.py    # best of 3 over 20,000 frames
"""

import time

from hil.can.codec import Encoder, Receiver, load_dbc

db = load_dbc()
enc = Encoder(db)
rx = Receiver(db, messages=["DYNO_Driver"])
msgs = [
    enc.encode("DYNO_Driver", {"accel_pedal": 0.2, "brake_cmd": 0.0, "vehicle_speed_kmh": 40.0})
    for _ in range(20000)
]
best_f = best_t = 9
for _ in range(3):
    rx = Receiver(db, messages=["DYNO_Driver"])
    t = time.perf_counter()
    for k, m in enumerate(msgs):
        rx.feed(m, k * 0.1)
    best_f = min(best_f, (time.perf_counter() - t) / len(msgs) * 1e6)
    t = time.perf_counter()
    for k in range(20000):
        rx.tick(k * 0.1)
    best_t = min(best_t, (time.perf_counter() - t) / 20000 * 1e6)
print(f"feed {best_f:.2f} us, tick {best_t:.2f} us per message")
