"""``hil replay LOG --bus SPEC [--speed X]`` and ``hil replay LOG --vcu [config] [--report F]``.

Bus playback (``--bus``) sends every data frame of the log onto a bus with its recorded timing.
Open-loop VCU replay (``--vcu``, :mod:`hil.rig.replay`) feeds the recorded plant frames to the VCU
logic and compares its commands with the recorded VCU frames, step by step: exit 0 when they are
identical, 1 when they differ, 2 on bad input.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hil.can.bus import CLOCKS, open_bus, parse_bus_spec
from hil.commands._common import add_bus_option_arguments, add_config_arguments, bus_options
from hil.errors import HilError
from hil.logs.decode import Frames, read_frames
from hil.logs.playback import check_speed, play
from hil.rerun.live import add_hil_rerun_arguments, save_frames

if TYPE_CHECKING:
    from hil.rig.replay import ReplayResult

EXIT_IDENTICAL, EXIT_DIFFER = 0, 1
#: Configuration options (argparse dests) that only apply to ``--vcu``.
_CONFIG_DESTS = ("config", "cycle", "strategy", "powertrain", "soc0", "seed", "step", "cap",
                 "cap_method")  # fmt: skip


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``replay`` subcommand."""
    parser = subparsers.add_parser(
        "replay",
        help="play a CAN log onto a bus (--bus), or replay it against the VCU logic (--vcu)",
        description="--bus: send every data frame of a CAN log (.log, .asc, .blf, .csv, .trc, "
        ".mf4) onto a bus, keeping the recorded spacing (scaled by --speed); remote, FD and "
        "error frames, and unparseable lines, are skipped and counted. --vcu: feed the recorded "
        "plant frames of a HIL log (lock-step, or real-time with --clock realtime) to the VCU "
        "logic (open loop) and compare its commands with the recorded ones per step; the "
        "configuration, clock included, defaults to the run.json "
        "beside the log, options override it. Exit 0 identical, 1 different, 2 bad input.",
    )
    parser.add_argument("log", metavar="LOG", help="CAN log file")
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument(
        "--bus",
        metavar="SPEC",
        help="bus to play onto: INTERFACE:CHANNEL of any python-can interface (socketcan:vcan0, "
        "vcan0, virtual:<name>, pcan:PCAN_USBBUS1, udp_multicast:239.0.0.1, ...)",
    )
    add_bus_option_arguments(parser)
    mode.add_argument(
        "--vcu",
        action="store_true",
        help="replay the log against the VCU logic and compare its commands",
    )
    parser.add_argument(
        "--speed",
        type=float,
        default=None,
        metavar="X",
        help="--bus: time scale, 1 recorded timing (default), 2 twice as fast, 0 flat out",
    )
    parser.add_argument(
        "--report", metavar="FILE", help="--vcu: write the comparison as JSON to FILE"
    )
    parser.add_argument(
        "--clock",
        choices=CLOCKS,
        default=None,
        help="--vcu: the recorded run's clock (default: run.json's, else lockstep); realtime "
        "replays each recorded VCU step on the plant frames logged before it",
    )
    add_hil_rerun_arguments(parser, default_save="LOG with .rrd for its suffix")
    add_config_arguments(parser, title="--vcu configuration (default: the run.json beside LOG)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Carry out ``hil replay``; returns the exit code."""
    if args.vcu:
        if args.speed is not None:
            raise HilError("--speed: only with --bus (the VCU replay runs as fast as it can)")
        return _replay_vcu(args)
    given = [f"--{d.replace('_', '-')}" for d in _CONFIG_DESTS if getattr(args, d) is not None]
    given += ["--no-regen"] if args.no_regen else []
    given += ["--set"] if args.set else []
    given += ["--report"] if args.report else []
    given += ["--clock"] if args.clock else []
    if given:
        raise HilError(f"{given[0]}: only with --vcu (bus playback sends the log as it is)")
    speed = check_speed(1.0 if args.speed is None else args.speed)
    frames = read_frames(args.log)
    code = _replay_on_bus(args, frames, speed)
    _log_to_rerun(args, frames)
    return code


def _log_to_rerun(args: argparse.Namespace, frames: Frames) -> None:
    """With --rerun: the played log, as ``hil decode --rerun`` logs it."""
    if args.rerun.enabled:
        print(save_frames(args.log, frames, args.rerun, args.rerun_recording_id))


def _replay_on_bus(args: argparse.Namespace, frames: Frames, speed: float) -> int:
    with open_bus(parse_bus_spec(args.bus, **bus_options(args))) as bus:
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


# --------------------------------------------------------------------------------------------
# --vcu


def _replay_vcu(args: argparse.Namespace) -> int:
    from hil.commands._common import write_json
    from hil.rig.replay import config_for_log, dbc_mismatch, read_run_json, replay_vcu

    log = Path(args.log)
    frames = read_frames(log)  # checks the suffix, emptiness and readability first
    given: dict[str, Any] = {d: getattr(args, d) for d in _CONFIG_DESTS}
    given["regen"] = False if args.no_regen else None
    given["clock"] = args.clock
    cap, cap_method = given.pop("cap"), given.pop("cap_method")
    sets = list(args.set)
    if cap is not None:
        sets.append(f"cycle.speed_cap_kmh={0.0 if cap.lower() == 'none' else cap}")
    if cap_method is not None:
        sets.append(f"cycle.cap_method={cap_method}")
    cfg, used, source = config_for_log(log, given, sets)
    doc = read_run_json(log)
    notes: list[str] = []
    warning = dbc_mismatch(log)
    if warning:
        notes.append(warning)
    if doc is not None and doc.get("status") not in (None, "completed"):
        why = f" ({doc['reason']})" if doc.get("reason") else ""
        notes.append(f"note: run.json says the run was {doc.get('status')}{why}")
    result = replay_vcu(frames, cfg, used["clock"])
    comp = result.comparison
    if result.end_frames_added:
        notes.append(
            "note: the log ends without a DYNO_Sync END frame (recording cut short?); "
            "the replay ended the VCU after the last recorded step"
        )
    if comp.not_compared_steps:
        notes.append(
            f"note: {comp.not_compared_steps} replayed step(s) outside the recorded VCU frames "
            "(the log starts late or ends early) not compared"
        )
    rec = comp.recorded
    if rec.invalid_frames or rec.unpaired_status:
        notes.append(
            f"note: {rec.invalid_frames} recorded VCU frame(s) with a bad CRC or length and "
            f"{rec.unpaired_status} VCU_Status frame(s) without their VCU_Demand not used"
        )
    for line in _report_lines(log, frames, result, used, source, notes):
        print(line)
    if args.report:
        doc_out = {
            "log": str(log),
            "run_json": None if doc is None else str(log.parent / "run.json"),
            "settings": used,
            "settings_source": source,
            "problems": frames.problems.as_dict(),
            "notes": notes,
            **result.as_dict(),
        }
        path = Path(args.report)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            write_json(path, doc_out)
        except OSError as exc:
            raise HilError(f"--report {path}: cannot write ({exc.strerror or exc})") from None
        print(f"report: {path}")
    _log_to_rerun(args, frames)
    return EXIT_IDENTICAL if comp.identical else EXIT_DIFFER


def _fmt(v: float) -> str:
    return "0" if v == 0 else f"{v:.4g}"


def _report_lines(
    log: Path,
    frames: Frames,
    result: ReplayResult,
    used: dict[str, Any],
    source: dict[str, str],
    notes: list[str],
) -> list[str]:
    """What ``hil replay --vcu`` prints: settings, problems, the table and the verdict."""
    comp = result.comparison
    where = {s: "" if source[s] == "run.json" else f" ({source[s]})" for s in used}
    lines = [
        f"replay: {log} against the VCU (open loop, {used['clock'].replace('lockstep', 'lock-step')}"
        f"{where['clock']})",
        f"settings: strategy {used['strategy']}{where['strategy']}, seed {used['seed']}"
        f"{where['seed']}, powertrain {used['powertrain']}{where['powertrain']}, regen "
        f"{'on' if used['regen'] else 'off'}{where['regen']}, step {used['step']:g} s"
        f"{where['step']}; vehicle {Path(used['config']).name}{where['config']}"
        + ("" if "set" not in source else f"; {source['set']}")
        + ("; all from run.json" if all(v == "run.json" for v in source.values()) else ""),
        f"log: {result.log_frames} frames, {result.frames_fed} fed to the VCU; "
        f"{result.steps} VCU steps in {result.wall_s:.3f} s ({result.steps_per_s:.0f} steps/s)",
    ]
    problems = frames.problems.describe()
    if problems:
        lines.append("skipped: " + "; ".join(problems))
    lines += notes
    head = (
        f"{'signal':<24} {'message':<14} {'max |diff|':>10} {'RMS diff':>10} "
        f"{'differing':>11}  first divergence"
    )
    lines += [head, "-" * len(head)]
    for s in comp.signals:
        first = (
            "-"
            if s.first_divergence_step is None
            else f"{s.first_divergence_s:.1f} s (step {s.first_divergence_step})"
        )
        lines.append(
            f"{s.signal:<24} {s.message:<14} {_fmt(s.max_abs_diff):>10} {_fmt(s.rms_diff):>10} "
            f"{f'{s.differing_steps}/{s.steps}':>11}  {first}"
        )
    if comp.identical:
        lines.append(
            f"identical: the VCU reproduced every recorded command at all {comp.steps} steps"
        )
    else:
        bad = [s for s in comp.signals if not s.identical]
        k = comp.first_divergence_step
        lines.append(
            f"differ: {len(bad)} of {len(comp.signals)} signals differ, first at "
            f"{k * comp.dt_s:.1f} s (step {k}): {', '.join(s.signal for s in bad)}"
        )
    return lines
