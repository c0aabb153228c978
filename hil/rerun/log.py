"""Stream per-step traces to the rerun viewer and save them as ``.rrd`` recordings.

One table, :data:`CHANNELS`, maps each trace column (docs/architecture.md) to its entity path,
series label and colour; everything else here is derived from it. Time is the ``sim_time``
timeline, a duration in seconds.

- batch: :func:`log_trace` sends whole columns (one ``send_columns`` call per entity);
- live: :class:`StepLogger` logs one step (``set_time`` + ``log`` per entity);
- sinks: :func:`open_recording` saves to ``.rrd``, spawns and/or connects a viewer, at once;
- reading back: :func:`read_rrd` through a local catalog server (``rr.server.Server``).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import logging
import os
import socket
import sys
import urllib.parse
import uuid
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hil.errors import HilError

if TYPE_CHECKING:  # rerun is imported when first used: `hil --help` and option parsing stay fast
    import pandas as pd
    import pyarrow as pa
    import rerun as rr
    import rerun.blueprint as rrb

    from hil.rerun.native import NativeRecording

log = logging.getLogger(__name__)

#: The timeline every series is logged on (a duration, seconds from the cycle start).
TIMELINE = "sim_time"
#: Default viewer port (``rerun`` listens on it, ``spawn`` starts one there).
DEFAULT_PORT = 9876
#: Where ``--rerun save`` without a path writes (DESIGN.md: recordings/).
DEFAULT_RECORDINGS_DIR = Path("recordings")


@dataclass(frozen=True, slots=True)
class Channel:
    """One logged series: trace column, entity path, label shown in the viewer, RGB colour."""

    column: str
    entity: str
    label: str
    color: tuple[int, int, int]
    points: bool = False  # discrete values (mode): drawn as points, not a line


_GREY, _BLUE, _ORANGE = (150, 150, 150), (31, 119, 180), (255, 127, 14)
_RED, _GREEN, _BLACK, _PURPLE = (214, 39, 40), (44, 160, 44), (30, 30, 30), (148, 103, 189)

#: The single source: trace column -> entity path (+ label, colour). Measured dynamometer series
#: (columns ``*_dyno*``) live under ``dyno/``; the blueprint overlays each on its simulated twin.
CHANNELS: tuple[Channel, ...] = (
    Channel("speed_desired_kmh", "vehicle/speed/desired", "desired [km/h]", _GREY),
    Channel("speed_kmh", "vehicle/speed/actual", "actual (sim) [km/h]", _BLUE),
    Channel("speed_dyno_kmh", "dyno/speed", "dyno [km/h]", _ORANGE),
    Channel("distance_m", "vehicle/distance", "distance [m]", _BLUE),
    Channel("accel_pedal", "driver/accel_pedal", "accel pedal [0..1]", _GREEN),
    Channel("brake_cmd", "driver/brake_cmd", "brake cmd [0..1]", _RED),
    Channel("alpha", "vcu/alpha", "alpha = T_EM2/T_d", _PURPLE),
    Channel("mode", "vcu/mode", "mode", _BLACK, points=True),
    Channel("drive_torque_demand_nm", "vcu/drive_torque_demand", "T_d demand [Nm]", _BLACK),
    Channel("brake_torque_demand_nm", "vcu/brake_torque_demand", "brake demand [Nm]", _GREY),
    Channel("vcu_compute_us", "vcu/compute_us", "VCU compute [us]", _PURPLE),
    Channel("em1_torque_nm", "em1/torque", "EM1 (rear) [Nm]", _RED),
    Channel("em2_torque_nm", "em2/torque", "EM2 (front) [Nm]", _GREEN),
    Channel("em1_speed_rpm", "em1/speed", "EM1 [rpm]", _RED),
    Channel("em2_speed_rpm", "em2/speed", "EM2 [rpm]", _GREEN),
    Channel("em1_efficiency", "em1/efficiency", "EM1 efficiency", _RED),
    Channel("em2_efficiency", "em2/efficiency", "EM2 efficiency", _GREEN),
    Channel("em1_power_kw", "em1/power", "EM1 DC [kW]", _RED),
    Channel("em2_power_kw", "em2/power", "EM2 DC [kW]", _GREEN),
    Channel("em1_loss_kw", "em1/loss", "EM1 loss [kW]", _RED),
    Channel("em2_loss_kw", "em2/loss", "EM2 loss [kW]", _GREEN),
    Channel("friction_brake_power_kw", "brakes/friction_power", "friction [kW]", _GREY),
    Channel("hyd_brake_front_nm", "brakes/hyd_front", "hydraulic front [Nm]", _GREEN),
    Channel("hyd_brake_rear_nm", "brakes/hyd_rear", "hydraulic rear [Nm]", _RED),
    Channel("soc", "battery/soc", "SOC (sim)", _BLUE),
    Channel("soc_dyno", "dyno/soc", "SOC (dyno)", _ORANGE),
    Channel("battery_current_a", "battery/current", "current (sim) [A]", _BLUE),
    Channel("battery_current_dyno_a", "dyno/current", "current (dyno) [A]", _ORANGE),
    Channel("battery_voltage_v", "battery/voltage", "voltage (sim) [V]", _BLUE),
    Channel("battery_voltage_dyno_v", "dyno/voltage", "voltage (dyno) [V]", _ORANGE),
    Channel("battery_power_kw", "battery/power", "chemical power [kW]", _BLUE),
)

#: Trace column -> entity path, derived from :data:`CHANNELS`.
TRACE_ENTITIES: dict[str, str] = {c.column: c.entity for c in CHANNELS}


# ---------------------------------------------------------------------------------------------
# options and sinks


@dataclass(frozen=True, slots=True)
class RerunOptions:
    """Where a recording goes: an ``.rrd`` file, a spawned viewer, a viewer at a URL (any mix)."""

    save: Path | None = None
    spawn: bool = False
    connect: str | None = None

    @property
    def enabled(self) -> bool:
        """True when at least one sink is asked for."""
        return self.save is not None or self.spawn or self.connect is not None


def default_save_path(stem: str = "hil") -> Path:
    """``recordings/<stem>-<local time>.rrd``: where ``--rerun save`` writes without a path."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return DEFAULT_RECORDINGS_DIR / f"{stem}-{stamp}.rrd"


class _RerunAction(argparse.Action):
    """``--rerun save [PATH] | spawn | connect [URL]`` (also ``save=PATH``, ``connect=URL``)."""

    def __call__(self, parser, namespace, values, option_string=None):  # noqa: ANN001
        tokens = list(values)
        mode, _, inline = tokens[0].partition("=")
        extra = tokens[1:]
        if inline:
            extra.insert(0, inline)
        if len(extra) > 1:
            parser.error(f"{option_string} {mode}: expected at most one argument, got {extra}")
        opts: RerunOptions = getattr(namespace, self.dest, None) or RerunOptions()
        arg = extra[0] if extra else None
        if mode == "save":
            opts = replace(opts, save=Path(arg) if arg else default_save_path())
        elif mode == "spawn":
            if arg is not None:
                parser.error(f"{option_string} spawn: takes no argument, got {arg!r}")
            opts = replace(opts, spawn=True)
        elif mode == "connect":
            opts = replace(opts, connect=arg or f"rerun+http://127.0.0.1:{DEFAULT_PORT}/proxy")
        else:
            parser.error(f"{option_string}: expected save, spawn or connect, got {mode!r}")
        setattr(namespace, self.dest, opts)


class _RerunUrlAction(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None):  # noqa: ANN001
        opts: RerunOptions = getattr(namespace, self.dest, None) or RerunOptions()
        setattr(namespace, self.dest, replace(opts, connect=str(values)))


def add_rerun_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--rerun save|spawn|connect`` (repeatable) and ``--rerun-url``; ``args.rerun`` is a
    :class:`RerunOptions` (disabled when neither is given)."""
    group = parser.add_argument_group("rerun viewer")
    group.add_argument(
        "--rerun",
        nargs="+",
        action=_RerunAction,
        dest="rerun",
        default=RerunOptions(),
        metavar="MODE",
        help="log to rerun: 'save [FILE.rrd]' (default recordings/hil-<time>.rrd), 'spawn' a "
        "viewer, 'connect [URL]' to a running one; repeat to combine",
    )
    group.add_argument(
        "--rerun-url",
        action=_RerunUrlAction,
        dest="rerun",
        metavar="URL",
        help=f"viewer to connect to (default rerun+http://127.0.0.1:{DEFAULT_PORT}/proxy)",
    )


def normalize_url(url: str) -> str:
    """A viewer URL as rerun wants it: ``host:port`` and ``http://`` forms become
    ``rerun+http://host:port/proxy``; raise :class:`HilError` for anything else."""
    text = url.strip()
    if "://" not in text:
        text = f"rerun+http://{text}"
    parts = urllib.parse.urlsplit(text)
    scheme = {"http": "rerun+http", "https": "rerun+https"}.get(parts.scheme, parts.scheme)
    if scheme not in ("rerun", "rerun+http", "rerun+https") or not parts.hostname:
        raise HilError(
            f"--rerun connect: {url!r} is not a viewer URL; expected e.g. "
            f"rerun+http://127.0.0.1:{DEFAULT_PORT}/proxy or 127.0.0.1:{DEFAULT_PORT}"
        )
    try:
        port = parts.port or DEFAULT_PORT
    except ValueError:
        raise HilError(f"--rerun connect: {url!r} has an invalid port") from None
    return f"{scheme}://{parts.hostname}:{port}/proxy"


def _reachable(url: str, timeout_s: float = 0.5) -> bool:
    """True if something accepts TCP connections at the URL's host and port."""
    parts = urllib.parse.urlsplit(url)
    try:
        with socket.create_connection((parts.hostname, parts.port or DEFAULT_PORT), timeout_s):
            return True
    except OSError:
        return False


def _has_display() -> bool:
    """False on Linux/BSD without an X11 or Wayland display (a spawned viewer would die)."""
    if sys.platform.startswith(("linux", "freebsd", "openbsd")):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def new_recording_id() -> str:
    """A fresh recording id; pass the same one to every process that logs into one recording."""
    return str(uuid.uuid4())


def open_recording(
    app_id: str,
    recording_id: str | None,
    options: RerunOptions,
    *,
    blueprint: rrb.Blueprint | None = None,
    spawn_port: int = DEFAULT_PORT,
    batch: bool = False,
) -> rr.RecordingStream | NativeRecording:
    """A non-global recording streaming to every sink in ``options`` (file, spawned viewer,
    viewer URL) with ``blueprint`` (default :func:`default_blueprint`) sent along.

    A viewer that cannot be reached (or spawned) is one warning; the run goes on with the other
    sinks. With no sink at all the returned stream is disabled (logging is a no-op).

    ``batch=True`` (a caller that only uses :func:`log_trace` and :func:`close_recording`) with
    the default blueprint and no ``spawn`` returns a :class:`hil.rerun.native.NativeRecording`
    when :func:`hil.rerun.native.available`: the same file without importing rerun's Python
    layer."""
    recording_id = recording_id or new_recording_id()
    if batch and blueprint is None and not options.spawn:
        from hil.rerun import native as rerun_native

        if rerun_native.available():
            return _open_native(app_id, recording_id, options)
    import rerun as rr

    rec = rr.RecordingStream(app_id, recording_id=recording_id)
    sinks: list[rr.FileSink | rr.GrpcSink] = []
    if options.save is not None:
        sinks.append(rr.FileSink(_save_path(options.save)))
    urls: list[str] = []
    if options.spawn:
        url = f"rerun+http://127.0.0.1:{spawn_port}/proxy"
        problem = None
        if not _reachable(url):  # else a viewer already listens there: use it
            if not _has_display():
                problem = "no display (DISPLAY and WAYLAND_DISPLAY unset), not spawning a viewer"
            else:
                try:
                    rec.spawn(port=spawn_port, connect=False)
                except Exception as exc:  # the viewer binary missing, ...
                    problem = f"could not spawn a viewer ({exc})"
                else:
                    if not _reachable(url):
                        problem = f"the spawned viewer is not listening on port {spawn_port}"
        if problem is None:
            urls.append(url)
        else:
            log.warning("rerun: %s; going on without it", problem)
    url = _connect_url(options)
    if url is not None and url not in urls:
        urls.append(url)
    sinks.extend(rr.GrpcSink(u) for u in urls)
    if not sinks:
        return rr.RecordingStream(app_id, recording_id=recording_id, default_enabled=False)
    bp = blueprint if blueprint is not None else default_blueprint()
    rec.set_sinks(*sinks, default_blueprint=bp)
    log_series_styles(rec)
    _log_opened(recording_id, options, urls)
    return rec


def _save_path(path: Path) -> Path:
    """``--rerun save``'s file, its folder created; :class:`HilError` if it cannot be."""
    path = Path(path)
    if path.suffix != ".rrd":
        raise HilError(f"--rerun save: {path} should end in .rrd")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise HilError(f"--rerun save: cannot create {path.parent}: {exc}") from None
    return path


def _connect_url(options: RerunOptions) -> str | None:
    """``--rerun connect``'s URL when a viewer listens there, else None (one warning)."""
    if options.connect is None:
        return None
    url = normalize_url(options.connect)
    if _reachable(url):
        return url
    log.warning("rerun: no viewer reachable at %s; going on without it", url)
    return None


def _log_opened(recording_id: str, options: RerunOptions, urls: Sequence[str]) -> None:
    sinks = [str(options.save)] * (options.save is not None) + list(urls)
    log.info("rerun: recording %s -> %s", recording_id, ", ".join(sinks))


def _open_native(app_id: str, recording_id: str, options: RerunOptions) -> NativeRecording:
    """:func:`open_recording` for batch callers, through :mod:`hil.rerun.native`."""
    from hil.rerun import native as rerun_native

    save = _save_path(options.save) if options.save is not None else None
    url = _connect_url(options)
    urls = [url] if url is not None else []
    messages = []
    if save is not None or urls:  # no sink: a disabled stream, nothing to capture
        messages = rerun_native.cached_messages(
            app_id, BLUEPRINT_DEFINITION, default_blueprint, log_series_styles
        )
    rec = rerun_native.NativeRecording(
        app_id, recording_id, save=save, urls=urls, messages=messages
    )
    if rec.is_enabled():
        _log_opened(recording_id, options, urls)
    return rec


def close_recording(rec: rr.RecordingStream | NativeRecording, timeout_s: float = 10.0) -> None:
    """Flush everything to the sinks and close them (the ``.rrd`` footer gets written)."""
    try:
        rec.flush(timeout_sec=timeout_s)
    except RuntimeError as exc:  # a viewer that went away mid-run
        log.warning("rerun: flushing the recording failed (%s)", exc)
    rec.disconnect()


# ---------------------------------------------------------------------------------------------
# blueprint and styles


def _view(name: str, entities: Iterable[str]) -> rrb.TimeSeriesView:
    import rerun.blueprint as rrb

    return rrb.TimeSeriesView(name=name, origin="/", contents=[f"/{e}" for e in entities])


#: The default blueprint's views: (tab, view title, entity paths), read at a glance.
BLUEPRINT_VIEWS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("Overview", "Speed: desired / sim / dyno", ("vehicle/speed/**", "dyno/speed")),
    ("Overview", "Torque split alpha", ("vcu/alpha",)),
    ("Overview", "Motor torque vs demand", ("em1/torque", "em2/torque", "vcu/drive_torque_demand")),
    ("Overview", "SOC: sim / dyno", ("battery/soc", "dyno/soc")),
    ("Overview", "Motor efficiency", ("em1/efficiency", "em2/efficiency")),
    ("Overview", "Losses", ("em1/loss", "em2/loss", "brakes/friction_power")),
    ("Overview", "VCU mode", ("vcu/mode",)),
    ("Overview", "Driver", ("driver/accel_pedal", "driver/brake_cmd")),
    ("Battery, brakes, VCU", "Battery current", ("battery/current", "dyno/current")),
    ("Battery, brakes, VCU", "Battery voltage", ("battery/voltage", "dyno/voltage")),
    ("Battery, brakes, VCU", "Power", ("battery/power", "em1/power", "em2/power")),
    ("Battery, brakes, VCU", "Motor speed", ("em1/speed", "em2/speed")),
    (
        "Battery, brakes, VCU",
        "Brakes",
        ("vcu/brake_torque_demand", "brakes/hyd_front", "brakes/hyd_rear"),
    ),
    ("Battery, brakes, VCU", "VCU compute time", ("vcu/compute_us",)),
)


#: What the default blueprint and the series styles are made of: the native path's cache key.
BLUEPRINT_DEFINITION = (TIMELINE, BLUEPRINT_VIEWS, CHANNELS)


def default_blueprint() -> rrb.Blueprint:
    """Time-series views read at a glance (:data:`BLUEPRINT_VIEWS`): an overview grid (speed,
    alpha, torques, SOC, efficiencies, losses, mode, pedals) and a tab with electrics, brakes and
    VCU timing, on the ``sim_time`` timeline."""
    import rerun.blueprint as rrb

    tabs: dict[str, list[rrb.TimeSeriesView]] = {}
    for tab, title, entities in BLUEPRINT_VIEWS:
        tabs.setdefault(tab, []).append(_view(title, entities))
    grids = [rrb.Grid(*views, grid_columns=2, name=tab) for tab, views in tabs.items()]
    return rrb.Blueprint(
        rrb.Tabs(*grids),
        rrb.TimePanel(timeline=TIMELINE),
        collapse_panels=True,
    )


def log_series_styles(rec: rr.RecordingStream) -> None:
    """Static names and colours of every series (so legends read 'EM1 (rear) [Nm]')."""
    import rerun as rr

    for ch in CHANNELS:
        style = (
            rr.SeriesPoints(names=[ch.label], colors=[ch.color], marker_sizes=[2.0])
            if ch.points
            else rr.SeriesLines(names=[ch.label], colors=[ch.color])
        )
        rec.log(ch.entity, style, static=True)


# ---------------------------------------------------------------------------------------------
# logging


def log_trace(
    rec: rr.RecordingStream | NativeRecording, trace: pd.DataFrame, *, time_column: str = "time_s"
) -> int:
    """Send every known column of ``trace`` as one chunk per entity (``send_columns``, or
    :meth:`NativeRecording.send_scalars`); NaNs are left out. Returns the number of entities
    sent."""
    if time_column not in trace.columns:
        raise HilError(
            f"rerun trace: no {time_column!r} column; found {', '.join(map(str, trace.columns))}"
        )
    send = getattr(rec, "send_scalars", None)
    if send is None:  # a rerun RecordingStream
        import rerun as rr

        def send(entity: str, timeline: str, t: np.ndarray, v: np.ndarray) -> None:
            index = [rr.TimeColumn(timeline, duration=t)]
            rec.send_columns(entity, indexes=index, columns=rr.Scalars.columns(scalars=v))

    t = np.asarray(trace[time_column], dtype=np.float64)
    t_ok = np.isfinite(t)
    sent = 0
    for column, entity in TRACE_ENTITIES.items():
        if column not in trace.columns:
            continue
        values = np.asarray(trace[column], dtype=np.float64)
        keep = np.isfinite(values) & t_ok
        if keep.any():
            send(entity, TIMELINE, t[keep], values[keep])
            sent += 1
    return sent


class _OneScalar:
    """A ready arrow array posing as a component batch (rerun's ``ComponentBatchLike``)."""

    __slots__ = ("array",)

    def __init__(self, array: pa.Array) -> None:
        self.array = array

    def as_arrow_array(self) -> pa.Array:
        return self.array


class StepLogger:
    """Live logging, one step at a time (e.g. from a 10 Hz VCU loop).

    The row's values go into one arrow array per step; each entity gets a zero-copy slice of it,
    which skips rerun's per-value conversion (about twice as fast as ``rr.Scalars(v)``)."""

    def __init__(self, rec: rr.RecordingStream, columns: Iterable[str] | None = None) -> None:
        import pyarrow as pa
        import rerun as rr

        wanted = set(TRACE_ENTITIES) if columns is None else set(columns)
        self.rec = rec
        self._pa_array, self._float64 = pa.array, pa.float64()
        self._described = rr.DescribedComponentBatch
        self._scalars = rr.Scalars.descriptor_scalars()
        self._channels = [(c, e) for c, e in TRACE_ENTITIES.items() if c in wanted]
        self.steps = 0

    def log_step(self, time_s: float, row: Mapping[str, float]) -> None:
        """Log the known, finite values of ``row`` at ``time_s`` on the ``sim_time`` timeline."""
        entities: list[str] = []
        values: list[float] = []
        for column, entity in self._channels:
            v = row.get(column)
            if v is None:
                continue
            v = float(v)
            if v == v:  # not NaN
                entities.append(entity)
                values.append(v)
        self.rec.set_time(TIMELINE, duration=float(time_s))
        array = self._pa_array(values, type=self._float64)
        rec_log, described, scalars = self.rec.log, self._described, self._scalars
        for i, entity in enumerate(entities):
            rec_log(entity, [described(_OneScalar(array.slice(i, 1)), scalars)])
        self.steps += 1


# ---------------------------------------------------------------------------------------------
# reading back


def _cell(v: object) -> float:
    if v is None:
        return float("nan")
    if isinstance(v, np.ndarray | list):
        return float(v[0]) if len(v) else float("nan")
    return float(v)


def read_rrd(
    paths: str | Path | Sequence[str | Path],
    entities: Sequence[str] | None = None,
) -> pd.DataFrame:
    """Scalar series of ``.rrd`` file(s) as a DataFrame: ``time_s`` (from ``sim_time``) and one
    float column per entity path (no leading slash), NaN where an entity has no value.

    Several files holding the same recording id (e.g. plant and VCU processes) are read as one
    recording: each is registered as its own layer of one segment of a local catalog server."""
    import pandas as pd
    import rerun as rr

    files = [Path(paths)] if isinstance(paths, str | Path) else [Path(p) for p in paths]
    if not files:
        raise HilError("read_rrd: no .rrd file given")
    for f in files:
        if not f.is_file():
            raise HilError(f"read_rrd: {f} does not exist")
    exprs = [f"/{e.strip('/')}" for e in entities] if entities is not None else ["/**"]
    with rr.server.Server(host="127.0.0.1", datasets={"hil": [str(files[0].resolve())]}) as srv:
        client = srv.client()
        dataset = client.get_dataset("hil")
        if len(files) > 1:
            uris = [f.resolve().as_uri() for f in files[1:]]
            dataset.register(uris, layer_name=[f"layer{i}" for i in range(1, len(files))]).wait()
        segments = dataset.segment_ids()
        if len(segments) != 1:
            raise HilError(
                f"read_rrd: {', '.join(map(str, files))} hold {len(segments)} recordings "
                f"({', '.join(segments)}); expected one recording id"
            )
        raw = dataset.filter_contents(exprs).reader(index=TIMELINE).to_pandas()
    out = pd.DataFrame({"time_s": raw[TIMELINE].dt.total_seconds().to_numpy(dtype=np.float64)})
    for name in raw.columns:
        if not str(name).endswith(":Scalars:scalars"):
            continue
        entity = str(name).split(":", 1)[0].lstrip("/")
        out[entity] = np.array([_cell(v) for v in raw[name]], dtype=np.float64)
    return out.sort_values("time_s", kind="stable").reset_index(drop=True)
