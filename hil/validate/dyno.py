"""Measured dynamometer data: load it (CSV, XLSX or a CAN log) and validate a simulation against it.

The paper (section 4.2) validates its model on a chassis dynamometer over NEDC (even split, no
regeneration, SOC 90 % at the start): vehicle velocity and battery SOC recorded from the VCU over
CAN. :func:`load_dyno` reads such a recording into :class:`DynoData` (time, speed, SOC, optional
pack current and voltage, in s, km/h, fraction, A, V); :func:`validate` aligns it with a simulated
trace and returns a :class:`ValidationReport` (speed errors, drive-trace tolerance, end SOC,
energy).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import logging
import re
import tomllib
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hil.errors import HilError

log = logging.getLogger(__name__)

#: Logical fields of a dyno recording; time and speed are required.
FIELDS = ("time", "speed", "soc", "current", "voltage")
REQUIRED = ("time", "speed")
#: Suffixes read as CAN logs (decoded through ``hil.logs.decode`` with the project DBC).
CAN_LOG_SUFFIXES = (".log", ".asc", ".blf", ".mf4", ".trc")
TABLE_SUFFIXES = (".csv", ".txt", ".xlsx", ".xlsm")

#: Unit spellings (lower case, no spaces) -> factor to the internal unit.
UNITS: dict[str, dict[str, float]] = {
    "time": {"s": 1.0, "sec": 1.0, "ms": 1e-3, "msec": 1e-3, "min": 60.0},
    "speed": {"km/h": 1.0, "kmh": 1.0, "kph": 1.0, "m/s": 3.6, "mps": 3.6, "mph": 1.609344},
    "soc": {"fraction": 1.0, "1": 1.0, "-": 1.0, "percent": 0.01, "%": 0.01, "pct": 0.01},
    "current": {"a": 1.0, "ma": 1e-3},
    "voltage": {"v": 1.0, "mv": 1e-3, "kv": 1e3},
}
_UNIT_HELP = {
    "time": "s, ms or min",
    "speed": "km/h, m/s or mph",
    "soc": "fraction or percent",
    "current": "A or mA",
    "voltage": "V, mV or kV",
}
_INTERNAL_UNIT = {"time": "s", "speed": "km/h", "soc": "fraction", "current": "A", "voltage": "V"}

#: Header names recognised without a map (compared lower case, units and non-alphanumerics out).
_ALIASES: dict[str, tuple[str, ...]] = {
    "time": ("time", "t", "ts", "times", "timestamp", "zeit", "tsec", "time_s", "t_s"),
    "speed": ("velocity", "speed", "vehiclespeed", "vehiclespeedkmh", "speedkmh", "v", "vspeed"),
    "soc": ("soc", "stateofcharge", "batterysoc", "socpct", "bmssoc"),
    "current": ("current", "batterycurrent", "packcurrent", "packcurrenta", "i", "ibat"),
    "voltage": ("voltage", "batteryvoltage", "packvoltage", "packvoltagev", "u", "ubat", "vbat"),
}
#: Signals of ``dbc/dual_ev.dbc`` a CAN log gives the fields from.
CAN_SIGNALS = {
    "speed": "vehicle_speed_kmh",
    "soc": "soc",
    "current": "pack_current_a",
    "voltage": "pack_voltage_v",
}


# ---------------------------------------------------------------------------------------------
# data


@dataclasses.dataclass
class DynoData:
    """A measured run on the internal units: time s (as in the file; CAN logs from their first
    frame or the DYNO_Sync step), speed km/h, SOC fraction, pack current A (> 0 discharging),
    voltage V."""

    time_s: np.ndarray
    speed_kmh: np.ndarray
    soc: np.ndarray | None = None
    current_a: np.ndarray | None = None
    voltage_v: np.ndarray | None = None
    source: str = ""
    columns: dict[str, str] = dataclasses.field(default_factory=dict)  # field -> file column
    units: dict[str, str] = dataclasses.field(default_factory=dict)  # field -> unit read as
    comments: list[str] = dataclasses.field(default_factory=list)  # header comment lines
    notes: list[str] = dataclasses.field(default_factory=list)  # what loading warned about

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample."""
        return float(self.time_s[-1] - self.time_s[0]) if len(self.time_s) else 0.0

    def to_frame(self) -> pd.DataFrame:
        """The rerun columns (``hil.rerun.log.CHANNELS``): ``time_s``, ``speed_dyno_kmh``,
        ``soc_dyno``, ``battery_current_dyno_a``, ``battery_voltage_dyno_v`` (those present)."""
        df = pd.DataFrame({"time_s": self.time_s, "speed_dyno_kmh": self.speed_kmh})
        for name, arr in (
            ("soc_dyno", self.soc),
            ("battery_current_dyno_a", self.current_a),
            ("battery_voltage_dyno_v", self.voltage_v),
        ):
            if arr is not None:
                df[name] = arr
        return df


# ---------------------------------------------------------------------------------------------
# options: --map, --units, --map-file


def parse_mapping(text: str, option: str = "--map") -> dict[str, str]:
    """``"time=Time[s],speed=Velocity"`` -> ``{"time": "Time[s]", "speed": "Velocity"}``."""
    out: dict[str, str] = {}
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        key, sep, value = part.partition("=")
        key = key.strip().lower()
        if not sep or not value.strip():
            raise HilError(f"{option}: {part!r} should be FIELD=VALUE, e.g. speed=Velocity")
        if key not in FIELDS:
            raise HilError(f"{option}: unknown field {key!r}; expected one of {', '.join(FIELDS)}")
        out[key] = value.strip()
    return out


def load_map_file(path: str | Path) -> tuple[dict[str, str], dict[str, str]]:
    """A TOML map: ``[columns]`` field = "file column" and ``[units]`` field = "unit"."""
    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise HilError(f"--map-file: {p} does not exist") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise HilError(f"--map-file: {p} is not valid TOML ({exc})") from None
    unknown = set(raw) - {"columns", "units"}
    if unknown:
        raise HilError(
            f"--map-file: {p} has unknown table(s) {', '.join(sorted(unknown))}; "
            "expected [columns] and [units]"
        )
    result = []
    for table in ("columns", "units"):
        sec = raw.get(table, {})
        if not isinstance(sec, dict) or not all(isinstance(v, str) for v in sec.values()):
            raise HilError(f"--map-file: {p} [{table}] should map field names to strings")
        bad = set(sec) - set(FIELDS)
        if bad:
            raise HilError(
                f"--map-file: {p} [{table}] has unknown field(s) {', '.join(sorted(bad))}; "
                f"expected {', '.join(FIELDS)}"
            )
        result.append({k.lower(): v for k, v in sec.items()})
    return result[0], result[1]


# ---------------------------------------------------------------------------------------------
# reading


def _norm_name(name: str) -> str:
    base = re.sub(r"[\[\(].*?[\]\)]", "", str(name)).lower()
    return re.sub(r"[^a-z0-9]", "", base)


def _header_unit(name: str) -> str | None:
    m = re.search(r"[\[\(]\s*([^\]\)]+?)\s*[\]\)]", str(name))
    return m.group(1) if m else None


def _unit_key(unit: str) -> str:
    return re.sub(r"\s+", "", unit).lower()


def _read_text_table(p: Path) -> tuple[pd.DataFrame, list[str]]:
    try:
        text = p.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        text = p.read_text(encoding="latin-1")
    except OSError as exc:
        raise HilError(f"dyno file {p}: cannot read ({exc.strerror or exc})") from None
    lines = text.splitlines()
    comments: list[str] = []
    i = 0
    while i < len(lines) and (lines[i].lstrip().startswith("#") or not lines[i].strip()):
        if lines[i].strip():
            comments.append(lines[i].lstrip("# ").rstrip())
        i += 1
    if i >= len(lines):
        raise HilError(f"dyno file {p}: empty, expected a header line and data rows")
    header = lines[i]
    delim = max((",", ";", "\t"), key=header.count)
    if header.count(delim) == 0:
        delim = ","
    unit_row: list[str] = []
    if i + 1 < len(lines) and lines[i + 1].strip() and not re.search(r"\d", lines[i + 1]):
        unit_row = [u.strip() for u in lines[i + 1].split(delim)]  # a row of units under the header
        del lines[i + 1]
    body = "\n".join(lines[i:])
    decimal = "."
    if delim != "," and re.search(r"\d,\d", "\n".join(lines[i + 1 : i + 20])):
        decimal = ","
    try:
        df = pd.read_csv(io.StringIO(body), sep=delim, decimal=decimal, quoting=csv.QUOTE_MINIMAL)
    except (pd.errors.ParserError, ValueError) as exc:
        raise HilError(
            f"dyno file {p}: not a readable table ({str(exc).splitlines()[0]})"
        ) from None
    df.columns = [str(c).strip() for c in df.columns]
    if unit_row:
        df.attrs["units_row"] = {c: u for c, u in zip(df.columns, unit_row, strict=False) if u}
    return df, comments


def _read_xlsx(p: Path) -> tuple[pd.DataFrame, list[str]]:
    try:
        raw = pd.read_excel(p, header=None, engine="openpyxl")
    except Exception as exc:  # openpyxl raises many kinds for a broken workbook
        raise HilError(f"dyno file {p}: not a readable workbook ({exc})") from None
    comments: list[str] = []
    start = 0
    for start in range(len(raw) + 1):
        if start == len(raw):
            raise HilError(f"dyno file {p}: empty, expected a header row and data rows")
        first = raw.iloc[start].dropna()
        if first.empty:
            continue
        if str(first.iloc[0]).lstrip().startswith("#"):
            comments.append(str(first.iloc[0]).lstrip("# ").rstrip())
            continue
        break
    header = [str(c).strip() for c in raw.iloc[start]]
    df = raw.iloc[start + 1 :].reset_index(drop=True)
    df.columns = header
    df = df.loc[:, [c != "nan" for c in header]]
    return df, comments


def _read_can_log(p: Path, resample_s: float) -> tuple[pd.DataFrame, list[str]]:
    try:
        from hil.can.codec import load_dbc
        from hil.logs import decode as logdecode
    except ImportError as exc:
        raise HilError(f"dyno file {p}: CAN logs need hil.logs.decode ({exc})") from None
    frames = logdecode.read_frames(p)
    decoded = logdecode.decode_frames(frames, load_dbc())
    wide = decoded.to_wide(resample_s)
    if wide.empty:
        raise HilError(f"dyno file {p}: no frame of the DBC's messages found")
    wide = wide.reset_index()
    if "step_counter" in wide and wide["step_counter"].notna().any():
        # lock-step HIL logs: DYNO_Sync carries the step, the plant's own time base
        wide["time_s"] = wide["step_counter"] * resample_s
        wide = wide[wide["time_s"].notna()]
    else:
        wide["time_s"] = wide["t_s"] - float(wide["t_s"].iloc[0])
    return wide, [f"CAN log decoded with the project DBC, resampled at {resample_s:g} s"]


def _find_column(
    df: pd.DataFrame, field: str, mapped: str | None, p: Path, hint: str
) -> str | None:
    cols = list(df.columns)
    if mapped is not None:
        if mapped in cols:
            return mapped
        by_lower = {c.lower(): c for c in cols}
        if mapped.lower() in by_lower:
            return by_lower[mapped.lower()]
        raise HilError(
            f"dyno file {p}: no column {mapped!r} for {field} ({hint}); "
            f"columns found: {', '.join(cols)}"
        )
    aliases = _ALIASES[field]
    for c in cols:
        if _norm_name(c) in aliases:
            return c
    return None


def _to_numeric(series: pd.Series, field: str) -> tuple[np.ndarray, bool]:
    values = pd.to_numeric(series, errors="coerce").to_numpy(dtype=np.float64)
    if field == "time" and np.isnan(values).all() and len(series):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "could not infer format"
            stamps = pd.to_datetime(series, errors="coerce")
        if stamps.notna().any():
            secs = (stamps - stamps.dropna().iloc[0]).dt.total_seconds()
            return secs.to_numpy(dtype=np.float64), True
    return values, False


def load_dyno(
    path: str | Path,
    column_map: Mapping[str, str] | None = None,
    units: Mapping[str, str] | None = None,
    *,
    can_resample_s: float = 0.1,
) -> DynoData:
    """Read a dynamometer recording (CSV/TXT, XLSX, or a CAN log ``.log/.asc/.blf/.mf4/.trc``).

    ``column_map`` maps fields (time, speed, soc, current, voltage) to file columns (default:
    recognised header names such as ``Time[s]``, ``Velocity``, ``SOC``); ``units`` overrides the
    units in the headers (time s|ms|min, speed km/h|m/s|mph, soc fraction|percent, else the
    defaults s, km/h, and percent when SOC exceeds 1.5). Problems with the data (time going
    back, duplicated times, gaps, NaNs) are warnings, each with its count, kept in ``notes``."""
    p = Path(path)
    column_map = {k.lower(): v for k, v in (column_map or {}).items()}
    units = {k.lower(): v for k, v in (units or {}).items()}
    for k in (*column_map, *units):
        if k not in FIELDS:
            raise HilError(f"dyno map: unknown field {k!r}; expected one of {', '.join(FIELDS)}")
    if not p.exists():
        raise HilError(f"dyno file {p} does not exist")
    suffix = p.suffix.lower()
    if suffix in CAN_LOG_SUFFIXES:
        df, comments = _read_can_log(p, can_resample_s)
        present = {k: v for k, v in CAN_SIGNALS.items() if v in df.columns}
        column_map = {"time": "time_s", **present, **column_map}
        units = {"time": "s", "speed": "km/h", "soc": "fraction", **units}
    elif suffix in (".xlsx", ".xlsm"):
        df, comments = _read_xlsx(p)
    elif suffix in (".csv", ".txt", ""):
        df, comments = _read_text_table(p)
    else:
        known = ", ".join((*TABLE_SUFFIXES, *CAN_LOG_SUFFIXES))
        raise HilError(f"dyno file {p}: unknown format {suffix!r}; expected one of {known}")

    # a second header row with units (as many acquisition tools write)
    unit_row: dict[str, str] = dict(df.attrs.get("units_row", {}))
    if not unit_row and len(df) and all(pd.isna(pd.to_numeric(df.iloc[0], errors="coerce"))):
        unit_row = {c: str(v).strip() for c, v in df.iloc[0].items() if pd.notna(v)}
        df = df.iloc[1:].reset_index(drop=True)
    if df.empty:
        raise HilError(f"dyno file {p}: no data rows under the header")

    hint = "set it with --map FIELD=COLUMN or [columns] in --map-file"
    chosen: dict[str, str] = {}
    for field in FIELDS:
        col = _find_column(df, field, column_map.get(field), p, hint)
        if col is not None:
            chosen[field] = col
    missing = [f for f in REQUIRED if f not in chosen]
    if missing:
        raise HilError(
            f"dyno file {p}: no {' and no '.join(missing)} column found ({hint}); "
            f"columns found: {', '.join(map(str, df.columns))}"
        )

    notes: list[str] = []

    def warn(msg: str) -> None:
        notes.append(msg)
        log.warning("dyno file %s: %s", p, msg)

    data: dict[str, np.ndarray] = {}
    read_units: dict[str, str] = {}
    for field, col in chosen.items():
        values, was_datetime = _to_numeric(df[col], field)
        bad = int(np.isnan(values).sum() - df[col].isna().sum())
        if bad > 0:
            warn(f"{bad} non-numeric value(s) in column {col!r} ({field}) read as NaN")
        if np.isnan(values).all():
            if field in REQUIRED:
                raise HilError(f"dyno file {p}: column {col!r} ({field}) has no numeric value")
            warn(f"column {col!r} ({field}) has no numeric value; ignored")
            continue
        unit = units.get(field) or unit_row.get(col) or _header_unit(col)
        if was_datetime:
            unit = "s"
        if unit is None:
            if field == "soc":
                peak = float(np.nanmax(values))
                unit = "percent" if peak > 1.5 else "fraction"
                log.info(
                    "dyno file %s: soc column %r peaks at %g, read as %s",
                    p,
                    col,
                    peak,
                    unit,
                )
            else:
                unit = _INTERNAL_UNIT[field]
        factor = UNITS[field].get(_unit_key(unit))
        if factor is None:
            raise HilError(
                f"dyno file {p}: unit {unit!r} of column {col!r} ({field}) not understood; "
                f"expected {_UNIT_HELP[field]} (override with --units {field}=UNIT)"
            )
        if field == "soc":
            peak = float(np.nanmax(values)) * factor
            if peak > 1.5:
                raise HilError(
                    f"dyno file {p}: soc column {col!r} reaches {np.nanmax(values):g} in unit "
                    f"{unit!r}, i.e. above 150 %; expected fraction 0..1 or percent 0..100 "
                    "(--units soc=percent)"
                )
        data[field] = values * factor
        read_units[field] = unit

    # rows without time or speed are dropped; NaNs elsewhere stay (interpolation skips them)
    t, v = data["time"], data["speed"]
    nan_rows = ~(np.isfinite(t) & np.isfinite(v))
    for field in ("time", "speed"):
        n = int((~np.isfinite(data[field])).sum())
        if n:
            warn(f"{n} NaN {field} value(s) in column {chosen[field]!r}; rows dropped")
    for field in ("soc", "current", "voltage"):
        if field in data:
            n = int(np.isnan(data[field][~nan_rows]).sum())
            if n:
                warn(f"{n} NaN {field} value(s) in column {chosen[field]!r}; skipped")
    keep = ~nan_rows
    data = {k: a[keep] for k, a in data.items()}
    if len(data["time"]) < 2:
        raise HilError(f"dyno file {p}: fewer than 2 rows with a time and a speed")

    t = data["time"]
    backwards = int((np.diff(t) < 0).sum())
    if backwards:
        warn(f"time goes back {backwards} time(s); rows sorted by time")
        order = np.argsort(t, kind="stable")
        data = {k: a[order] for k, a in data.items()}
        t = data["time"]
    dup = np.concatenate(([False], np.diff(t) == 0))
    if dup.any():
        warn(f"{int(dup.sum())} duplicated time stamp(s); first sample of each kept")
        data = {k: a[~dup] for k, a in data.items()}
        t = data["time"]
    dt = np.diff(t)
    median_dt = float(np.median(dt))
    gaps = dt > 2.0 * median_dt
    if gaps.any():
        warn(
            f"{int(gaps.sum())} gap(s) longer than 2x the median step {median_dt:g} s "
            f"(longest {float(dt.max()):g} s at t = {float(t[:-1][gaps][np.argmax(dt[gaps])]):g} s)"
        )
    if "time" not in units and not _header_unit(chosen["time"]) and median_dt >= 50:
        warn(f"median time step is {median_dt:g} s; if that is ms say --units time=ms")
    if float(np.nanmax(data["speed"])) > 300:
        warn(f"speed reaches {np.nanmax(data['speed']):g} km/h; check --units speed=...")

    dyno = DynoData(
        time_s=data["time"],
        speed_kmh=data["speed"],
        soc=data.get("soc"),
        current_a=data.get("current"),
        voltage_v=data.get("voltage"),
        source=str(p),
        columns=chosen,
        units=read_units,
        comments=comments,
        notes=notes,
    )
    log.info(
        "dyno file %s: %d samples over %.1f s, %s",
        p,
        len(dyno.time_s),
        dyno.duration_s,
        ", ".join(f"{f}={c!r} [{read_units[f]}]" for f, c in chosen.items() if f in read_units),
    )
    return dyno


# ---------------------------------------------------------------------------------------------
# validation


@dataclasses.dataclass
class ValidationReport:
    """Simulation vs dynamometer over the time overlap (speeds km/h, SOC fraction, energy kWh)."""

    source: str
    n_samples: int
    overlap_start_s: float
    overlap_end_s: float
    sim_duration_s: float
    dyno_duration_s: float
    offset_s: float | None  # estimated dyno lag behind the sim (> 0: dyno later)
    offset_applied: bool
    speed_rmse_dyno_vs_sim_kmh: float
    speed_max_dyno_vs_sim_kmh: float
    speed_rmse_sim_vs_desired_kmh: float
    speed_max_sim_vs_desired_kmh: float
    speed_rmse_dyno_vs_desired_kmh: float
    speed_max_dyno_vs_desired_kmh: float
    inside_tolerance_sim: float  # share of samples inside the drive-trace tolerance
    inside_tolerance_dyno: float
    band_kmh: float
    window_s: float
    soc_start_sim: float
    soc_end_sim: float
    soc_start_dyno: float | None
    soc_end_dyno: float | None
    soc_end_error: float | None  # sim - dyno, fraction
    energy_sim_kwh: float | None
    energy_dyno_kwh: float | None
    energy_error_pct: float | None  # (sim - dyno) / dyno
    energy_method: str
    notes: list[str] = dataclasses.field(default_factory=list)

    @property
    def overlap_s(self) -> float:
        """Duration the validation covers."""
        return self.overlap_end_s - self.overlap_start_s

    def to_dict(self) -> dict[str, Any]:
        """Plain values (JSON-ready)."""
        d = dataclasses.asdict(self)
        d["overlap_s"] = self.overlap_s
        return d

    def to_markdown(self, title: str = "Validation against dynamometer data") -> str:
        """A Markdown report: overlap, speed, tolerance, SOC and energy tables, notes."""

        def f(x: float | None, fmt: str = "{:.3f}") -> str:
            return "-" if x is None or not np.isfinite(x) else fmt.format(x)

        def pct(x: float | None) -> str:
            return "-" if x is None or not np.isfinite(x) else f"{100 * x:.2f} %"

        def pp(x: float | None) -> str:
            return "-" if x is None or not np.isfinite(x) else f"{100 * x:+.2f} pp"

        off = "not estimated" if self.offset_s is None else f"{self.offset_s:+.2f} s"
        if self.offset_s is not None:
            off += " (applied)" if self.offset_applied else " (reported, not applied)"
        lines = [
            f"# {title}",
            "",
            f"Measured data: `{self.source}`",
            "",
            f"- overlap: {self.overlap_start_s:.1f} s to {self.overlap_end_s:.1f} s "
            f"({self.overlap_s:.1f} s, {self.n_samples} samples on the simulation grid); "
            f"simulation {self.sim_duration_s:.1f} s, dyno {self.dyno_duration_s:.1f} s",
            f"- time offset of the dyno data (cross-correlation of speed, within +-5 s): {off}",
            "",
            "## Speed",
            "",
            "| comparison | RMSE [km/h] | max abs error [km/h] |",
            "|---|---:|---:|",
            f"| dyno vs simulation | {f(self.speed_rmse_dyno_vs_sim_kmh)} "
            f"| {f(self.speed_max_dyno_vs_sim_kmh)} |",
            f"| simulation vs desired | {f(self.speed_rmse_sim_vs_desired_kmh)} "
            f"| {f(self.speed_max_sim_vs_desired_kmh)} |",
            f"| dyno vs desired | {f(self.speed_rmse_dyno_vs_desired_kmh)} "
            f"| {f(self.speed_max_dyno_vs_desired_kmh)} |",
            "",
            f"Inside the drive-trace tolerance (+-{self.band_kmh:g} km/h, +-{self.window_s:g} s): "
            f"simulation {pct(self.inside_tolerance_sim)}, dyno {pct(self.inside_tolerance_dyno)}.",
            "",
            "## SOC and energy",
            "",
            "| quantity | simulation | dyno | error (sim - dyno) |",
            "|---|---:|---:|---:|",
            f"| SOC at start | {pct(self.soc_start_sim)} | {pct(self.soc_start_dyno)} | "
            f"{pp(None if self.soc_start_dyno is None else self.soc_start_sim - self.soc_start_dyno)} |",
            f"| SOC at end | {pct(self.soc_end_sim)} | {pct(self.soc_end_dyno)} "
            f"| {pp(self.soc_end_error)} |",
            f"| energy [kWh] ({self.energy_method}) | {f(self.energy_sim_kwh)} "
            f"| {f(self.energy_dyno_kwh)} | {f(self.energy_error_pct, '{:+.2f} %')} |",
        ]
        if self.notes:
            lines += ["", "## Notes", ""] + [f"- {n}" for n in self.notes]
        return "\n".join(lines) + "\n"


def _interp_finite(t: np.ndarray, x: np.ndarray, grid: np.ndarray) -> np.ndarray:
    ok = np.isfinite(x)
    if ok.sum() < 2:
        return np.full(len(grid), np.nan)
    return np.interp(grid, t[ok], x[ok])


def _rmse_max(err: np.ndarray) -> tuple[float, float]:
    e = err[np.isfinite(err)]
    if not len(e):
        return float("nan"), float("nan")
    return float(np.sqrt(np.mean(e**2))), float(np.max(np.abs(e)))


def inside_tolerance(
    time_s: np.ndarray,
    actual_kmh: np.ndarray,
    desired_kmh: np.ndarray,
    band_kmh: float = 2.0,
    window_s: float = 1.0,
) -> np.ndarray:
    """Per sample: is the actual speed within ``band_kmh`` of the desired speed at some instant
    within ``+-window_s``? The desired trace is piecewise linear between its samples, so over a
    window it takes every value between its minimum and maximum there."""
    t = np.asarray(time_s, dtype=np.float64)
    d = np.asarray(desired_kmh, dtype=np.float64)
    a = np.asarray(actual_kmh, dtype=np.float64)
    lo_idx = np.searchsorted(t, t - window_s - 1e-9, side="left")
    hi_idx = np.searchsorted(t, t + window_s + 1e-9, side="right")
    # sparse tables of min/max over index ranges (O(n log n))
    n = len(t)
    mins, maxs = [d.copy()], [d.copy()]
    k = 1
    while 2 * k <= n:
        prev_min, prev_max = mins[-1], maxs[-1]
        mins.append(np.minimum(prev_min[:-k], prev_min[k:]))
        maxs.append(np.maximum(prev_max[:-k], prev_max[k:]))
        k *= 2
    length = hi_idx - lo_idx
    level = np.floor(np.log2(np.maximum(length, 1))).astype(int)
    wmin = np.empty(n)
    wmax = np.empty(n)
    for lev in np.unique(level):
        sel = level == lev
        span = 1 << lev
        left, right = lo_idx[sel], hi_idx[sel] - span
        wmin[sel] = np.minimum(mins[lev][left], mins[lev][right])
        wmax[sel] = np.maximum(maxs[lev][left], maxs[lev][right])
    return (a >= wmin - band_kmh) & (a <= wmax + band_kmh)


def estimate_offset(
    sim_t: np.ndarray,
    sim_v: np.ndarray,
    dyno_t: np.ndarray,
    dyno_v: np.ndarray,
    max_offset_s: float = 5.0,
    step_s: float = 0.05,
) -> float:
    """The constant lag (s) of the dyno speed behind the simulated one, by least squares over
    lags in ``+-max_offset_s`` (the peak of their cross-correlation), refined by a parabola."""
    lags = np.arange(-max_offset_s, max_offset_s + step_s / 2, step_s)
    cost = np.full(len(lags), np.inf)
    ok = np.isfinite(dyno_v)
    dt_, dv_ = dyno_t[ok], dyno_v[ok]
    for i, lag in enumerate(lags):
        # dyno at t + lag should match the sim at t
        shifted = sim_t + lag
        inside = (shifted >= dt_[0]) & (shifted <= dt_[-1])
        if inside.sum() < 10:
            continue
        diff = np.interp(shifted[inside], dt_, dv_) - sim_v[inside]
        cost[i] = float(np.mean(diff**2))
    i = int(np.argmin(cost))
    if not np.isfinite(cost[i]):
        return 0.0
    if 0 < i < len(lags) - 1 and np.isfinite(cost[i - 1]) and np.isfinite(cost[i + 1]):
        c0, c1, c2 = cost[i - 1], cost[i], cost[i + 1]
        denom = c0 - 2 * c1 + c2
        if denom > 0:
            return float(lags[i] + 0.5 * step_s * (c0 - c2) / denom)
    return float(lags[i])


def validate(
    sim_trace: pd.DataFrame,
    dyno: DynoData,
    *,
    cycle_trace: pd.DataFrame | None = None,
    estimate_time_offset: bool = True,
    apply_offset: bool = False,
    max_offset_s: float = 5.0,
    band_kmh: float = 2.0,
    window_s: float = 1.0,
    capacity_ah: float = 375.0,
    nominal_voltage_v: float = 115.2,
) -> ValidationReport:
    """Compare a simulated trace (docs/architecture.md columns) with measured dyno data.

    The dyno series are interpolated onto the simulation's time grid over the overlap of both.
    Desired speed: ``cycle_trace`` (``time_s`` and ``speed_kmh`` or ``speed_desired_kmh``) if
    given, else the trace's ``speed_desired_kmh``. Energy: ``∫U·I dt`` when the dyno data has
    current and voltage, else SOC drop x ``capacity_ah`` x ``nominal_voltage_v``, the same way
    for both sides."""
    for col in ("time_s", "speed_kmh", "soc"):
        if col not in sim_trace.columns:
            raise HilError(f"validate: simulated trace has no {col!r} column")
    st = sim_trace["time_s"].to_numpy(dtype=np.float64)
    sv = sim_trace["speed_kmh"].to_numpy(dtype=np.float64)
    notes: list[str] = []
    if dyno.comments:
        notes.append(f"source header: {dyno.comments[0]}")
    notes += [f"loading: {n}" for n in dyno.notes]

    if cycle_trace is not None:
        vcol = "speed_kmh" if "speed_kmh" in cycle_trace.columns else "speed_desired_kmh"
        if "time_s" not in cycle_trace.columns or vcol not in cycle_trace.columns:
            raise HilError("validate: cycle_trace needs time_s and speed_kmh columns")
        desired_full = np.interp(
            st, cycle_trace["time_s"].to_numpy(float), cycle_trace[vcol].to_numpy(float)
        )
    elif "speed_desired_kmh" in sim_trace.columns:
        desired_full = sim_trace["speed_desired_kmh"].to_numpy(dtype=np.float64)
    else:
        raise HilError("validate: no desired speed: give cycle_trace or a speed_desired_kmh column")

    offset: float | None = None
    if estimate_time_offset:
        offset = estimate_offset(st, sv, dyno.time_s, dyno.speed_kmh, max_offset_s)
        if abs(abs(offset) - max_offset_s) < 0.06:
            notes.append(
                f"the estimated time offset {offset:+.2f} s sits at the search limit "
                f"+-{max_offset_s:g} s: the data may not match this cycle"
            )
    dyno_t = dyno.time_s - (offset if (apply_offset and offset is not None) else 0.0)

    start = max(float(st[0]), float(dyno_t[0]))
    end = min(float(st[-1]), float(dyno_t[-1]))
    sel = (st >= start - 1e-9) & (st <= end + 1e-9)
    if end <= start or sel.sum() < 2:
        raise HilError(
            f"validate: no time overlap between the simulation ({st[0]:g}..{st[-1]:g} s) and "
            f"{dyno.source} ({dyno_t[0]:g}..{dyno_t[-1]:g} s)"
        )
    grid = st[sel]
    sim_len, dyno_len = float(st[-1] - st[0]), float(dyno_t[-1] - dyno_t[0])
    if abs(sim_len - dyno_len) > 1.0 or abs(st[0] - dyno_t[0]) > 1.0:
        msg = (
            f"the dyno data covers {dyno_t[0]:.1f}..{dyno_t[-1]:.1f} s, the simulation "
            f"{st[0]:.1f}..{st[-1]:.1f} s: validation runs on the overlap {start:.1f}..{end:.1f} s"
        )
        notes.append(msg)
        log.warning("validate: %s", msg)

    v_sim = sv[sel]
    v_des = desired_full[sel]
    v_dyno = _interp_finite(dyno_t, dyno.speed_kmh, grid)
    rmse_ds, max_ds = _rmse_max(v_dyno - v_sim)
    rmse_sd, max_sd = _rmse_max(v_sim - v_des)
    rmse_dd, max_dd = _rmse_max(v_dyno - v_des)
    in_sim = inside_tolerance(grid, v_sim, v_des, band_kmh, window_s)
    in_dyno = inside_tolerance(grid, v_dyno, v_des, band_kmh, window_s)

    soc_sim = sim_trace["soc"].to_numpy(dtype=np.float64)[sel]
    soc_dyno = (
        _interp_finite(dyno_t, dyno.soc, grid)
        if dyno.soc is not None
        else np.full(len(grid), np.nan)
    )
    has_soc = bool(np.isfinite(soc_dyno).any())
    soc_start_dyno = float(soc_dyno[0]) if has_soc else None
    soc_end_dyno = float(soc_dyno[-1]) if has_soc else None

    e_sim = e_dyno = None
    if dyno.current_a is not None and dyno.voltage_v is not None:
        method = "∫U·I dt"
        p_dyno = _interp_finite(dyno_t, dyno.current_a * dyno.voltage_v, grid)
        e_dyno = float(np.trapezoid(p_dyno, grid)) / 3.6e6
        if {"battery_current_a", "battery_voltage_v"} <= set(sim_trace.columns):
            p_sim = (sim_trace["battery_current_a"] * sim_trace["battery_voltage_v"]).to_numpy()
            e_sim = float(np.trapezoid(p_sim[sel], grid)) / 3.6e6
    elif has_soc:
        method = f"ΔSOC x {capacity_ah:g} Ah x {nominal_voltage_v:g} V"
        scale = capacity_ah * nominal_voltage_v / 1000.0
        e_sim = float(soc_sim[0] - soc_sim[-1]) * scale
        e_dyno = float(soc_dyno[0] - soc_dyno[-1]) * scale
        notes.append(
            "energy from the SOC drop: the dyno SOC's resolution limits it "
            f"(a 0.4 % SOC step is {0.004 * scale:.2f} kWh)"
        )
    else:
        method = "no SOC, current or voltage in the dyno data"
    err_pct = (
        100.0 * (e_sim - e_dyno) / e_dyno
        if e_sim is not None and e_dyno is not None and abs(e_dyno) > 1e-12
        else None
    )

    return ValidationReport(
        source=dyno.source,
        n_samples=int(len(grid)),
        overlap_start_s=float(grid[0]),
        overlap_end_s=float(grid[-1]),
        sim_duration_s=sim_len,
        dyno_duration_s=dyno_len,
        offset_s=offset,
        offset_applied=bool(apply_offset and offset is not None),
        speed_rmse_dyno_vs_sim_kmh=rmse_ds,
        speed_max_dyno_vs_sim_kmh=max_ds,
        speed_rmse_sim_vs_desired_kmh=rmse_sd,
        speed_max_sim_vs_desired_kmh=max_sd,
        speed_rmse_dyno_vs_desired_kmh=rmse_dd,
        speed_max_dyno_vs_desired_kmh=max_dd,
        inside_tolerance_sim=float(in_sim.mean()),
        inside_tolerance_dyno=float(in_dyno[np.isfinite(v_dyno)].mean()),
        band_kmh=band_kmh,
        window_s=window_s,
        soc_start_sim=float(soc_sim[0]),
        soc_end_sim=float(soc_sim[-1]),
        soc_start_dyno=soc_start_dyno,
        soc_end_dyno=soc_end_dyno,
        soc_end_error=None if soc_end_dyno is None else float(soc_sim[-1] - soc_end_dyno),
        energy_sim_kwh=e_sim,
        energy_dyno_kwh=e_dyno,
        energy_error_pct=err_pct,
        energy_method=method,
        notes=notes,
    )
