"""``hil replay LOG --bus SPEC [--speed X]``: play a recorded CAN log back onto a bus.

Modes: bus playback (``--bus``, below) sends every data frame of the log with its recorded
timing. Open-loop VCU replay (the VCU fed from the log, its commands compared with the recorded
ones) is a second mode to be added beside it, dispatched from :func:`run`.
"""

from __future__ import annotations

import argparse
import dataclasses
import threading
import time
from collections.abc import Callable

import can

from hil.bus import open_bus
from hil.errors import HilError
from hil.logdecode import Frames, read_frames
from hil.rerun_hil import add_hil_rerun_arguments, save_frames


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``replay`` subcommand."""
    parser = subparsers.add_parser(
        "replay",
        help="play a recorded CAN log back onto a bus with its original timing",
        description="Send every data frame of a CAN log (.log, .asc, .blf, .csv, .trc, .mf4) "
        "onto a bus, keeping the recorded spacing (scaled by --speed). Remote, FD and error "
        "frames, and unparseable lines, are skipped and counted.",
    )
    parser.add_argument("log", metavar="LOG", help="CAN log file")
    parser.add_argument(
        "--bus",
        metavar="SPEC",
        required=True,
        help="bus to play onto: socketcan:vcan0, vcan0 or virtual:<name>",
    )
    parser.add_argument(
        "--speed",
        type=float,
        default=1.0,
        metavar="X",
        help="time scale: 1 recorded timing, 2 twice as fast, 0 as fast as possible",
    )
    add_hil_rerun_arguments(parser, default_save="LOG with .rrd for its suffix")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Carry out ``hil replay`` (bus playback); returns the exit code."""
    speed = _check_speed(args.speed)
    frames = read_frames(args.log)
    code = _replay_on_bus(args, frames, speed)
    if args.rerun.enabled:  # the played log, as hil decode --rerun logs it
        print(save_frames(args.log, frames, args.rerun, args.rerun_recording_id))
    return code


def _check_speed(speed: float) -> float:
    if not speed >= 0 or speed == float("inf"):
        raise HilError(f"--speed {speed}: expected a number >= 0 (0: as fast as possible)")
    return float(speed)


def _replay_on_bus(args: argparse.Namespace, frames: Frames, speed: float) -> int:
    with open_bus(args.bus) as bus:
        stats = play(frames, bus, speed=speed)
    skipped = frames.problems.describe()
    print(
        f"replayed {stats.frames} frames onto {args.bus} in {stats.wall_s:.3f} s "
        f"(log span {stats.log_span_s:.3f} s, speed {speed:g}); "
        f"lateness max {stats.max_late_s * 1e3:.2f} ms, mean {stats.mean_late_s * 1e3:.3f} ms"
    )
    if skipped:
        print("skipped: " + "; ".join(skipped))
    return 0


@dataclasses.dataclass(frozen=True)
class PlaybackStats:
    """How a playback went: frames sent, wall time, and how late frames left their deadline."""

    frames: int
    wall_s: float
    log_span_s: float
    max_late_s: float
    mean_late_s: float


def play(
    frames: Frames,
    bus: can.BusABC,
    *,
    speed: float = 1.0,
    stop: threading.Event | None = None,
    clock: Callable[[], float] = time.perf_counter,
    sleep: Callable[[float], None] = time.sleep,
) -> PlaybackStats:
    """Send ``frames`` in order onto ``bus``, frame i at ``start + (t_i - t_0) / speed``.

    Absolute deadlines (no drift accumulates); a frame whose deadline has passed (including
    timestamps that go backwards) is sent at once. ``speed`` 0: no waiting. ``stop`` ends early.
    Send failures raise HilError naming the frame's line.
    """
    speed = _check_speed(speed)
    n = len(frames)
    if n == 0:
        return PlaybackStats(0, 0.0, 0.0, 0.0, 0.0)
    rel = (frames.t_s - frames.t_s[0]).tolist()
    ids = frames.can_id.tolist()
    ext = frames.extended.tolist()
    dlc = frames.dlc.tolist()
    lines = frames.line.tolist()
    data = frames.data
    late_max = late_sum = 0.0
    start = clock()
    sent = 0
    for i in range(n):
        if stop is not None and stop.is_set():
            break
        msg = can.Message(
            arbitration_id=ids[i],
            is_extended_id=ext[i],
            data=data[i, : dlc[i]].tobytes(),
        )
        if speed:
            deadline = start + rel[i] / speed
            wait = deadline - clock()
            if wait > 0:
                sleep(wait)
        else:
            deadline = clock()
        try:
            bus.send(msg)
        except can.CanError as exc:
            raise HilError(f"replay: sending the frame of line {lines[i]} failed: {exc}") from None
        late = clock() - deadline
        late_sum += late
        late_max = max(late_max, late)
        sent += 1
    wall = clock() - start
    return PlaybackStats(
        frames=sent,
        wall_s=wall,
        log_span_s=float(rel[-1]),
        max_late_s=late_max,
        mean_late_s=late_sum / sent if sent else 0.0,
    )
