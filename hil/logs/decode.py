"""Decode whole CAN logs into tables, fast: numpy arrays in, one pandas DataFrame per message out.

``read_frames`` turns a log into flat numpy arrays (:class:`Frames`): candump ``.log`` files with
a vectorised parser on the file's bytes, every other python-can format (``.asc``, ``.blf``,
``.csv``, ``.trc``, ``.mf4``) through ``can.LogReader``. ``decode_frames`` applies a DBC to those
arrays: for each message it selects its frames at once, views the payloads as little-endian
``uint64`` and extracts every Intel-order signal with a shift and a mask; it checks the E2E CRC-8
and alive counter of ``docs/architecture.md`` over all frames of a message at once too. Signals
the fast path does not cover (Motorola order, multiplexed, float) are decoded by cantools, frame
by frame.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hil.errors import HilError

log = logging.getLogger(__name__)

__all__ = [
    "CANDUMP_SUFFIX",
    "DecodedLog",
    "Frames",
    "Problems",
    "READER_SUFFIXES",
    "crc8_j1850_rows",
    "decode_frames",
    "decode_log",
    "parse_candump",
    "read_frames",
]

#: The suffix of candump logs, parsed by the vectorised reader.
CANDUMP_SUFFIX = ".log"
#: Suffixes read through python-can's ``can.LogReader``.
READER_SUFFIXES = (".asc", ".blf", ".csv", ".trc", ".mf4")

_CAN_ERR_FLAG = 0x20000000
_SENTINEL = np.iinfo(np.int64).max // 4


# --------------------------------------------------------------------------------------------
# Containers


@dataclasses.dataclass
class Problems:
    """What could not be read or decoded: counts, and the first line (1-based) of each kind.

    For candump ``.log`` files ``*_line`` fields are line numbers of the file; for the other
    formats they are 1-based record numbers in the order ``can.LogReader`` yields them.
    """

    garbage_lines: int = 0
    first_garbage_line: int | None = None
    truncated_last_line: bool = False
    truncated_line: int | None = None
    reader_error: str | None = None
    remote_frames: int = 0
    fd_frames: int = 0
    error_frames: int = 0
    unknown_id_frames: int = 0
    first_unknown_id_line: int | None = None
    short_frames: int = 0
    first_short_line: int | None = None
    decode_errors: int = 0
    first_decode_error_line: int | None = None

    def as_dict(self) -> dict[str, Any]:
        """All fields as a plain dict (JSON-ready)."""
        return dataclasses.asdict(self)

    def any(self) -> bool:
        """True when anything at all was skipped or suspicious."""
        return bool(
            self.garbage_lines
            or self.truncated_last_line
            or self.reader_error
            or self.remote_frames
            or self.fd_frames
            or self.error_frames
            or self.unknown_id_frames
            or self.short_frames
            or self.decode_errors
        )

    def describe(self) -> list[str]:
        """One human-readable line per kind of problem found (empty list: none)."""
        out = []
        if self.garbage_lines:
            out.append(
                f"{self.garbage_lines} unparseable line(s), first at line {self.first_garbage_line}"
            )
        if self.truncated_last_line:
            out.append(f"truncated last line {self.truncated_line} skipped")
        if self.reader_error:
            out.append(f"reader stopped early: {self.reader_error}")
        if self.remote_frames:
            out.append(f"{self.remote_frames} remote frame(s) skipped")
        if self.fd_frames:
            out.append(f"{self.fd_frames} CAN FD frame(s) skipped")
        if self.error_frames:
            out.append(f"{self.error_frames} error frame(s) skipped")
        if self.unknown_id_frames:
            out.append(
                f"{self.unknown_id_frames} frame(s) with ids not in the DBC, "
                f"first at line {self.first_unknown_id_line}"
            )
        if self.short_frames:
            out.append(
                f"{self.short_frames} frame(s) shorter than their message, "
                f"first at line {self.first_short_line}"
            )
        if self.decode_errors:
            out.append(
                f"{self.decode_errors} frame(s) cantools could not decode, "
                f"first at line {self.first_decode_error_line}"
            )
        return out


@dataclasses.dataclass
class Frames:
    """Classic CAN data frames of a log as flat arrays, in file order.

    ``data`` is zero-padded to 8 bytes; ``channel`` holds indices into ``channels``; ``line`` the
    1-based line (candump) or record number each frame came from.
    """

    t_s: np.ndarray  # float64, seconds (epoch or log-relative, as the file has it)
    can_id: np.ndarray  # uint32, 11 or 29 bit id
    extended: np.ndarray  # bool
    dlc: np.ndarray  # uint8, 0..8
    data: np.ndarray  # uint8, shape (n, 8), C-contiguous
    channel: np.ndarray  # uint16 index into channels
    channels: tuple[str, ...]
    line: np.ndarray  # uint32
    problems: Problems
    path: Path | None = None

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def duration_s(self) -> float:
        """Time from the first to the last frame (0 for fewer than two frames)."""
        if len(self) < 2:
            return 0.0
        return float(self.t_s.max() - self.t_s.min())

    @classmethod
    def empty(cls, problems: Problems | None = None) -> Frames:
        """A container with no frames."""
        return cls(
            t_s=np.zeros(0, np.float64),
            can_id=np.zeros(0, np.uint32),
            extended=np.zeros(0, bool),
            dlc=np.zeros(0, np.uint8),
            data=np.zeros((0, 8), np.uint8),
            channel=np.zeros(0, np.uint16),
            channels=(),
            line=np.zeros(0, np.uint32),
            problems=problems or Problems(),
        )


@dataclasses.dataclass
class DecodedLog:
    """A decoded log: one DataFrame per message (index ``t_s``), E2E statistics, problems."""

    tables: dict[str, pd.DataFrame]
    e2e: dict[str, dict[str, int]]
    problems: Problems
    frames: int
    duration_s: float

    @property
    def crc_errors(self) -> int:
        """CRC errors over all messages."""
        return sum(v["crc_errors"] for v in self.e2e.values())

    @property
    def counter_errors(self) -> int:
        """Alive-counter errors (repeats plus jumps) over all messages."""
        return sum(v["counter_errors"] for v in self.e2e.values())

    def column_names(self) -> dict[tuple[str, str], str]:
        """Wide-table column of each (message, signal): the signal name, ``msg.signal`` if shared."""
        seen: dict[str, int] = {}
        for table in self.tables.values():
            for col in table.columns:
                seen[col] = seen.get(col, 0) + 1
        return {
            (msg, col): (col if seen[col] == 1 else f"{msg}.{col}")
            for msg, table in self.tables.items()
            for col in table.columns
        }

    def to_wide(self, resample_s: float | None = None) -> pd.DataFrame:
        """All signals in one table, one column per signal, index ``t_s``.

        Without ``resample_s`` there is one row per frame (NaN in the columns of other messages).
        With it, every signal is put on the grid ``t0 + k * resample_s`` by last-value hold (NaN
        before a message's first frame).
        """
        names = self.column_names()
        parts = []
        for msg, table in self.tables.items():
            if table.empty:
                continue
            parts.append(table.rename(columns={c: names[(msg, c)] for c in table.columns}))
        if not parts:
            return pd.DataFrame(index=pd.Index([], name="t_s", dtype=np.float64))
        if resample_s is None:
            wide = pd.concat(parts, axis=0, sort=False)
            return wide.sort_index(kind="stable")
        if not resample_s > 0:
            raise HilError(f"resample interval must be > 0 s, got {resample_s}")
        t0 = min(float(p.index.min()) for p in parts)
        t1 = max(float(p.index.max()) for p in parts)
        n = int(np.floor((t1 - t0) / resample_s + 1e-9)) + 1
        grid = pd.DataFrame({"t_s": t0 + np.arange(n, dtype=np.float64) * resample_s})
        out = grid
        for part in parts:
            if not part.index.is_monotonic_increasing:
                part = part.sort_index(kind="stable")
            right = part.reset_index()
            out = pd.merge_asof(out, right, on="t_s", direction="backward")
        return out.set_index("t_s")


# --------------------------------------------------------------------------------------------
# Reading


def read_frames(path: str | Path) -> Frames:
    """Read every classic CAN data frame of a log; remote, FD and error frames are counted only.

    ``.log`` (candump ``-L``/python-can) uses the vectorised parser; ``.asc``, ``.blf``, ``.csv``,
    ``.trc`` and ``.mf4`` go through ``can.LogReader``. Raises HilError for an unknown suffix, a
    missing, unreadable or empty file, or a file with no frame at all.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix != CANDUMP_SUFFIX and suffix not in READER_SUFFIXES:
        known = ", ".join((CANDUMP_SUFFIX, *READER_SUFFIXES))
        raise HilError(f"log {p}: unknown log format {suffix or '(no suffix)'!r}, expected {known}")
    try:
        size = p.stat().st_size
    except OSError as exc:
        raise HilError(f"log {p}: cannot read ({exc.strerror or exc})") from None
    if not p.is_file():
        raise HilError(f"log {p}: not a regular file")
    if size == 0:
        raise HilError(f"log {p}: empty file, expected CAN frames")
    if suffix == CANDUMP_SUFFIX:
        try:
            buf = p.read_bytes()
        except OSError as exc:
            raise HilError(f"log {p}: cannot read ({exc.strerror or exc})") from None
        frames = parse_candump(buf)
    else:
        frames = _read_with_python_can(p)
    frames.path = p
    pr = frames.problems
    skipped = pr.remote_frames + pr.fd_frames + pr.error_frames
    if len(frames) == 0 and skipped == 0:
        where = f" (line {pr.first_garbage_line})" if pr.first_garbage_line else ""
        detail = f": {pr.reader_error}" if pr.reader_error else ""
        raise HilError(f"log {p}: no CAN frame found{where}{detail}")
    return frames


def _with_sentinels(pos: np.ndarray, count: int = 4) -> np.ndarray:
    out = np.empty(pos.size + count, np.int64)
    out[: pos.size] = pos
    out[pos.size :] = _SENTINEL
    return out


def _hex_tables() -> tuple[np.ndarray, np.ndarray]:
    """ASCII -> nibble (0xFF if not hex), and little-endian char pair -> byte (0x100 if not hex)."""
    nib = np.full(256, 0xFF, np.uint8)
    for i, c in enumerate(b"0123456789"):
        nib[c] = i
    for i, c in enumerate(b"abcdef"):
        nib[c] = 10 + i
        nib[c - 32] = 10 + i
    hi = nib.astype(np.uint16)[np.arange(65536) & 0xFF]
    lo = nib.astype(np.uint16)[np.arange(65536) >> 8]
    pair = np.where((hi == 0xFF) | (lo == 0xFF), 0x100, (hi << 4) | lo).astype(np.uint16)
    return nib, pair


_HEX, _HEX_PAIR = _hex_tables()

_ONES = np.uint64(0x0101010101010101)
_HIGH = np.uint64(0x8080808080808080)


def _swar_digits(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Value of 8 ASCII decimal digits in each little-endian uint64 (first char most significant).

    Returns (value as int64, bad) where ``bad`` flags words with a byte outside '0'..'9'.
    """
    bad = ((w | (w + _ONES * np.uint64(0x46)) | (w - _ONES * np.uint64(0x30))) & _HIGH) != 0
    v = w - _ONES * np.uint64(0x30)
    v = ((v * np.uint64(10)) + (v >> np.uint64(8))) & np.uint64(0x00FF00FF00FF00FF)
    v = ((v * np.uint64(100)) + (v >> np.uint64(16))) & np.uint64(0x0000FFFF0000FFFF)
    v = ((v * np.uint64(10000)) + (v >> np.uint64(32))) & np.uint64(0xFFFFFFFF)
    return v.astype(np.int64), bad


def _line_layout(line: bytes) -> tuple[int, ...] | None:
    """Field positions ``(len, dot, sp1, sp2, hash, data_end)`` of one candump data-frame line."""
    sp1 = line.find(b" ")
    sp2 = line.find(b" ", sp1 + 1)
    if sp1 < 3 or sp2 < 0 or line[:1] != b"(" or line[sp1 - 1 : sp1] != b")":
        return None
    dot = line.find(b".", 0, sp1)
    h = line.find(b"#", sp2)
    if dot < 2 or h < 0:
        return None
    sp3 = line.find(b" ", h)
    de = len(line) if sp3 < 0 else sp3
    return (len(line), dot, sp1, sp2, h, de)


@dataclasses.dataclass
class _Group:
    """Parsed rows of one layout group (arrays of the group's length)."""

    rows: np.ndarray  # indices into the line table
    ok: np.ndarray  # row parsed as a data frame
    t_s: np.ndarray
    can_id: np.ndarray
    ext: np.ndarray
    dlc: np.ndarray
    data: np.ndarray
    chan: np.ndarray


_CHUNK_ROWS = 1 << 14  # rows per block: the working set of one block stays in L2 cache
_FLAG16 = np.uint64(0xFF00FF00FF00FF00)


def _parse_lines(
    a: np.ndarray,
    s: np.ndarray,
    lay: tuple[int, ...],
    channels: list[str],
    step: int | None = None,
) -> tuple[np.ndarray, ...] | None:
    """Parse the lines starting at ``s`` that should have layout ``lay``, block by block.

    Returns (ok, t_s, can_id, ext, dlc, data, chan), or None when the layout itself cannot be a
    data frame. ``ok`` is False for any row that does not fully match the layout (delimiters,
    digits, hex), which the caller re-examines.
    """
    length, dr, p1r, p2r, hr, der = lay
    ni, nf = dr - 1, p1r - 2 - dr
    idw = hr - p2r - 1
    nhex = der - hr - 1
    has_dir = der < length
    if ni < 1 or nf < 0 or not 1 <= idw <= 8 or nhex % 2 or nhex > 16 or p2r - p1r < 2:
        return None
    if has_dir and der + 2 != length:
        return None
    n = s.size
    ok = np.empty(n, bool)
    t_s = np.empty(n, np.float64)
    can_id = np.empty(n, np.uint32)
    data = np.zeros((n, 8), np.uint8)
    chan = np.empty(n, np.uint16)
    nbytes = nhex // 2
    if step is None:  # evenly spaced lines are read through a strided view, not gathered
        step = 0
        if n > 1:
            d = np.diff(s)
            if d[0] >= length and (d == d[0]).all():
                step = int(d[0])
    cols = np.arange(length)
    delims = [(0, 40), (p1r - 1, 41), (dr, 46), (p1r, 32), (p2r, 32), (hr, 35)]
    if has_dir:
        delims.append((der, 32))
    first_chan = None
    for lo in range(0, n, _CHUNK_ROWS):
        hi = min(n, lo + _CHUNK_ROWS)
        c = hi - lo
        if step:
            m = np.lib.stride_tricks.as_strided(
                a[s[lo] :], shape=(c, length), strides=(step, 1), writeable=False
            )
        else:
            m = a[s[lo:hi, None] + cols]
        good = m[:, 0] == 40
        for col, ch in delims[1:]:
            good &= m[:, col] == ch
        if has_dir:
            flag = m[:, der + 1] | np.uint8(0x20)
            good &= (flag == 114) | (flag == 116)  # 'r', 't'
        # timestamp: all digits right-aligned in 16 chars, parsed 8 at a time (SWAR)
        if ni + nf <= 16:
            blk = np.full((c, 16), 48, np.uint8)
            blk[:, 16 - ni - nf : 16 - nf] = m[:, 1:dr]
            if nf:
                blk[:, 16 - nf :] = m[:, dr + 1 : p1r - 1]
            val, bad = _swar_digits(blk.view("<u8"))
            good &= ~(bad[:, 0] | bad[:, 1])
            # one correctly rounded division: the same double as float() of the text
            t_s[lo:hi] = (val[:, 0] * 100_000_000 + val[:, 1]) / float(10**nf)
        else:
            t_s[lo:hi] = [_float_or_nan(bytes(r[1 : p1r - 1])) for r in m]
            good &= ~np.isnan(t_s[lo:hi])
        cid = np.zeros(c, np.uint32)
        for col in range(p2r + 1, hr):
            nib = _HEX.take(m[:, col])
            good &= nib != 0xFF
            cid <<= np.uint32(4)
            cid |= nib
        can_id[lo:hi] = cid
        if nbytes:
            pairs = np.zeros((c, 8), np.uint16)
            hexpairs = np.ascontiguousarray(m[:, hr + 1 : der]).view("<u2").astype(np.intp)
            pairs[:, :nbytes] = _HEX_PAIR.take(hexpairs)
            pw = pairs.view("<u8")
            good &= ((pw[:, 0] | pw[:, 1]) & _FLAG16) == 0
            data[lo:hi] = pairs  # low bytes
        cw = m[:, p1r + 1 : p2r]
        if first_chan is None:
            first_chan = cw[0].copy()
            code0 = _channel_code(channels, bytes(first_chan).decode("ascii", "replace"))
        if all((cw[:, k] == first_chan[k]).all() for k in range(first_chan.size)):
            chan[lo:hi] = code0
        else:
            good &= (cw != 32).all(axis=1)
            names, inv = np.unique(
                np.ascontiguousarray(cw).view(f"S{p2r - p1r - 1}").ravel(), return_inverse=True
            )
            table = np.array(
                [_channel_code(channels, x.decode("ascii", "replace")) for x in names], np.uint16
            )
            chan[lo:hi] = table[inv.ravel()]
        ok[lo:hi] = good
    ext = np.full(n, idw > 3)
    dlc = np.full(n, nbytes, np.uint8)
    return ok, t_s, can_id, ext, dlc, data, chan


def _float_or_nan(text: bytes) -> float:
    try:
        return float(text)
    except ValueError:
        return float("nan")


def _layout_keys(
    a: np.ndarray, s: np.ndarray, e: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-line layout found by searching delimiters: (structurally ok, fd, remote, layout key)."""
    nb = a.size
    last = nb - 1
    sp = _with_sentinels(np.flatnonzero(a == 32))
    i1 = np.searchsorted(sp, s)
    p1, p2, p3, p4 = sp[i1], sp[i1 + 1], sp[i1 + 2], sp[i1 + 3]
    ok = (p2 < e) & (p4 >= e) & (p1 > s + 2)
    has_dir = p3 < e
    ok &= a[s] == 40
    ok &= a[np.minimum(p1 - 1, last)] == 41
    de = np.where(has_dir, p3, e)
    dots = _with_sentinels(np.flatnonzero(a == 46))
    d = dots[np.searchsorted(dots, s)]
    ok &= (d > s + 1) & (d < p1 - 1)
    hashes = _with_sentinels(np.flatnonzero(a == 35))
    h = hashes[np.searchsorted(hashes, p2)]
    ok &= (h > p2 + 1) & (h < de) & (h - p2 - 1 <= 8)
    nxt = np.where(h + 1 < de, a[np.minimum(h + 1, last)], 0)
    fd = ok & (nxt == 35)
    remote = ok & ((nxt | 0x20) == ord("r"))
    ok &= ~(fd | remote) & (e - s < 256)
    key = np.zeros(s.size, np.int64)
    for k, rel in enumerate((e - s, d - s, p1 - s, p2 - s, h - s, de - s)):
        key |= np.clip(rel, 0, 255).astype(np.int64) << (8 * k)
    return ok, fd, remote, key


def _unpack_key(key: int) -> tuple[int, ...]:
    return tuple((key >> (8 * k)) & 0xFF for k in range(6))


def parse_candump(buf: bytes | bytearray | memoryview) -> Frames:
    """Parse the bytes of a candump log (``(ts) chan id#data [R|T]``) with numpy, no Python loop.

    Lines of equal length are parsed column-wise as a fixed-width byte matrix (a zero-copy
    strided view when every line has the same length), against the field positions of their
    first line. Lines that do not fit are located by delimiter search and parsed the same way;
    what still does not parse is counted as garbage. A last line without newline is kept only if
    it has the layout of the line before it (else it counts as truncated).
    """
    a = np.frombuffer(buf, np.uint8)
    nb = a.size
    problems = Problems()
    if nb == 0:
        return Frames.empty(problems)
    channels: list[str] = []
    tail = bool(a[-1] != 10)
    first_nl = bytes(a[: 1 << 12]).find(b"\n")
    length = first_nl if first_nl >= 0 else -1
    regular = (
        0 < length < 256
        and a[length - 1] != 13
        and (nb % (length + 1) == 0 or (tail and nb % (length + 1) == length))
    )
    if regular:
        nlines = (nb + 1) // (length + 1)
        regular = bool((a[length :: length + 1] == 10).all())
    if regular:
        starts = np.arange(nlines, dtype=np.int64) * (length + 1)
        ends = starts + length
    else:
        nl = np.flatnonzero(a == 10)
        nlines = nl.size + int(tail)
        starts = np.empty(nlines, np.int64)
        ends = np.empty(nlines, np.int64)
        starts[0] = 0
        starts[1:] = nl[: nlines - 1] + 1
        ends[: nl.size] = nl
        if tail:
            ends[-1] = nb
        has = ends > starts
        ends -= has & (a[np.maximum(ends - 1, 0)] == 13)  # CRLF
    line_len = ends - starts
    # blank lines are skipped silently
    rows = np.arange(nlines) if regular else np.flatnonzero(line_len > 0)

    groups: list[_Group] = []
    leftover: list[np.ndarray] = []
    if regular:
        by_len = [(length, rows)]
    else:
        lens = line_len[rows]
        counts = np.bincount(np.minimum(lens, 256))
        by_len = []
        if counts.size > 256 and counts[256]:
            leftover.append(rows[lens >= 256])
        order = np.argsort(lens, kind="stable") if np.count_nonzero(counts[:256]) > 1 else None
        if order is None:
            if counts[:256].any():
                by_len.append((int(lens[0]), rows[lens < 256]))
        else:
            srt = lens[order]
            for ln in np.flatnonzero(counts[:256]):
                lo, hi = np.searchsorted(srt, [ln, ln + 1])
                by_len.append((int(ln), rows[order[lo:hi]]))
    for ln, grows in by_len:
        s = starts[grows]
        lay = _line_layout(bytes(a[s[0] : s[0] + ln]))
        res = None
        if lay is not None:
            res = _parse_lines(a, s, lay, channels, step=length + 1 if regular else None)
        if res is None:
            leftover.append(grows)
            continue
        ok = res[0]
        groups.append(_Group(grows, *res))
        if not ok.all():
            leftover.append(grows[~ok])

    # rows the length templates did not fit: find their delimiters one by one
    fd_rows = np.zeros(0, np.int64)
    remote_rows = np.zeros(0, np.int64)
    garbage = [np.zeros(0, np.int64)]
    if leftover:
        lrows = np.sort(np.concatenate(leftover))
        ok, fd, remote, key = _layout_keys(a, starts[lrows], ends[lrows])
        fd_rows, remote_rows = lrows[fd], lrows[remote]
        garbage.append(lrows[~(ok | fd | remote)])
        if ok.any():
            okrows, k_ok = lrows[ok], key[ok]
            uniq, inv = np.unique(k_ok, return_inverse=True)
            for g, k in enumerate(uniq):
                grows = okrows[inv == g]
                lay = _unpack_key(int(k))
                res = _parse_lines(a, starts[grows], lay, channels)
                if res is None:
                    garbage.append(grows)
                    continue
                groups.append(_Group(grows, *res))
                garbage.append(grows[~res[0]])
    # the good rows of every group, back in file order
    if groups:
        sel = [g.ok for g in groups]
        if len(groups) == 1 and sel[0].all():
            order = None
            cat_rows = groups[0].rows
        else:
            cat_rows = np.concatenate([g.rows[k] for g, k in zip(groups, sel, strict=True)])
            order = np.argsort(cat_rows, kind="stable")
            cat_rows = cat_rows[order]

        def pick(field: str) -> np.ndarray:
            if order is None:
                return getattr(groups[0], field)
            parts = [getattr(g, field)[k] for g, k in zip(groups, sel, strict=True)]
            return np.concatenate(parts)[order]

        t_s, can_id, ext = pick("t_s"), pick("can_id"), pick("ext")
        dlc, data, chan = pick("dlc"), pick("data"), pick("chan")
    else:
        frames = Frames.empty(problems)
        t_s, can_id, ext, dlc, data, chan = (
            frames.t_s,
            frames.can_id,
            frames.extended,
            frames.dlc,
            frames.data,
            frames.channel,
        )
        cat_rows = np.zeros(0, np.int64)
    bad = np.concatenate(garbage)

    # a last line without newline must look like the line before it
    if tail and rows.size and rows[-1] == nlines - 1:
        last_row = nlines - 1
        prev_ok = (
            rows.size > 1
            and cat_rows.size > 1
            and cat_rows[-1] == last_row
            and cat_rows[-2] == rows[-2]
            and line_len[last_row] == line_len[rows[-2]]
        )
        if not prev_ok:
            problems.truncated_last_line = True
            problems.truncated_line = int(last_row + 1)
            bad = bad[bad != last_row]
            fd_rows = fd_rows[fd_rows != last_row]
            remote_rows = remote_rows[remote_rows != last_row]
            if cat_rows.size and cat_rows[-1] == last_row:
                t_s, can_id, ext, dlc, data, chan = (
                    x[:-1] for x in (t_s, can_id, ext, dlc, data, chan)
                )
                cat_rows = cat_rows[:-1]
    problems.fd_frames = int(fd_rows.size)
    problems.remote_frames = int(remote_rows.size)
    problems.garbage_lines = int(bad.size)
    if bad.size:
        problems.first_garbage_line = int(bad.min() + 1)
    # error frames (CAN_ERR_FLAG in a 29-bit id field) are counted and dropped
    err = ext & ((can_id & np.uint32(_CAN_ERR_FLAG)) != 0)
    if err.any():
        problems.error_frames = int(err.sum())
        keep = ~err
        t_s, can_id, ext, dlc, data, chan = (x[keep] for x in (t_s, can_id, ext, dlc, data, chan))
        cat_rows = cat_rows[keep]
    return Frames(
        t_s=np.ascontiguousarray(t_s, np.float64),
        can_id=can_id.astype(np.uint32, copy=False),
        extended=ext,
        dlc=dlc,
        data=np.ascontiguousarray(data),
        channel=chan,
        channels=tuple(channels),
        line=(cat_rows + 1).astype(np.uint32),
        problems=problems,
    )


def _channel_code(channels: list[str], name: str) -> int:
    try:
        return channels.index(name)
    except ValueError:
        channels.append(name)
        return len(channels) - 1


def _read_with_python_can(p: Path) -> Frames:
    """Read any python-can log format into Frames (Python loop, about 0.2-0.4 M frames/s)."""
    import can

    problems = Problems()
    t_s: list[float] = []
    ids: list[int] = []
    ext: list[bool] = []
    dlcs: list[int] = []
    payload = bytearray()
    chans: list[int] = []
    lines: list[int] = []
    channels: list[str] = []
    codes: dict[Any, int] = {}
    try:
        reader = can.LogReader(p)
    except Exception as exc:  # python-can raises many types for a malformed header
        raise HilError(f"log {p}: cannot open as {p.suffix} ({_one_line(exc)})") from None
    record = 0
    try:
        for msg in reader:
            record += 1
            if msg.is_error_frame:
                problems.error_frames += 1
                continue
            if msg.is_remote_frame:
                problems.remote_frames += 1
                continue
            if msg.is_fd:
                problems.fd_frames += 1
                continue
            raw = bytes(msg.data)[:8]
            t_s.append(float(msg.timestamp))
            ids.append(msg.arbitration_id)
            ext.append(bool(msg.is_extended_id))
            dlcs.append(len(raw))
            payload += raw.ljust(8, b"\0")
            ch = msg.channel
            code = codes.get(ch)
            if code is None:
                code = _channel_code(channels, "" if ch is None else str(ch))
                codes[ch] = code
            chans.append(code)
            lines.append(record)
    except Exception as exc:  # a truncated or corrupt file: keep what was read
        problems.reader_error = f"after record {record}: {_one_line(exc)}"
        log.warning("log %s: %s", p, problems.reader_error)
    finally:
        try:
            reader.stop()
        except Exception:  # noqa: BLE001 - closing a broken reader must not hide the data
            pass
    n = len(t_s)
    return Frames(
        t_s=np.asarray(t_s, np.float64),
        can_id=np.asarray(ids, np.uint32),
        extended=np.asarray(ext, bool),
        dlc=np.asarray(dlcs, np.uint8),
        data=np.frombuffer(bytes(payload), np.uint8).reshape(n, 8).copy(),
        channel=np.asarray(chans, np.uint16),
        channels=tuple(channels),
        line=np.asarray(lines, np.uint32),
        problems=problems,
    )


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


# --------------------------------------------------------------------------------------------
# E2E: CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xor-out 0xFF) and the 4-bit alive counter


def _crc8_table() -> np.ndarray:
    t = np.zeros(256, np.uint8)
    for b in range(256):
        crc = b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        t[b] = crc
    return t


_CRC8 = _crc8_table()


def _crc8_register(init: int, data: Iterable[int]) -> int:
    """CRC-8 (poly 0x1D) register after ``data`` from ``init``, no final xor."""
    crc = init
    for b in data:
        crc = int(_CRC8[crc ^ b])
    return crc


def crc8_j1850_rows(rows: np.ndarray) -> np.ndarray:
    """CRC-8 SAE J1850 (AUTOSAR ``Crc_CalculateCRC8``) of every row of a uint8 matrix."""
    rows = np.asarray(rows, np.uint8)
    crc = np.full(rows.shape[0], 0xFF, np.uint8)
    for k in range(rows.shape[1]):
        crc = _CRC8[crc ^ rows[:, k]]
    return crc ^ np.uint8(0xFF)


@dataclasses.dataclass(frozen=True)
class _PayloadCrc:
    """The E2E CRC of an 8-byte frame as an affine map: one lookup per pair of payload bytes.

    The CRC register update is linear over GF(2), so the CRC over (data id, bytes 1..7) is a
    constant (from the init value and the data id) xor one table per byte position; tables of
    byte pairs halve the lookups.
    """

    const: int
    pair12: np.ndarray  # index b1 | b2 << 8
    pair34: np.ndarray
    pair56: np.ndarray
    single7: np.ndarray

    @classmethod
    def for_frame_id(cls, frame_id: int) -> _PayloadCrc:
        seed = _crc8_register(0xFF, (frame_id & 0xFF, (frame_id >> 8) & 0xFF))
        const = _crc8_register(seed, [0] * 7) ^ 0xFF
        pos = []
        for k in range(7):
            pos.append(
                np.array(
                    [_crc8_register(0, [0] * k + [b] + [0] * (6 - k)) for b in range(256)],
                    np.uint8,
                )
            )

        def pair(i: int, j: int) -> np.ndarray:
            return (pos[i][None, :] ^ pos[j][:, None]).ravel()

        return cls(const, pair(0, 1), pair(2, 3), pair(4, 5), pos[6])

    def of(self, w: np.ndarray) -> np.ndarray:
        """CRC of each frame given its payload as a little-endian uint64."""
        wi = w.view(np.int64)  # signed view: the shifted, masked values index without a cast
        crc = self.pair12[(wi >> 8) & 0xFFFF]
        crc ^= self.pair34[(wi >> 24) & 0xFFFF]
        crc ^= self.pair56[(wi >> 40) & 0xFFFF]
        crc ^= self.single7[(wi >> 56) & 0xFF]
        crc ^= np.uint8(self.const)
        return crc


def _counter_errors(counter: np.ndarray) -> tuple[int, int]:
    """(repeats, jumps) of a 4-bit alive counter that should advance by 1 mod 16 per frame."""
    if counter.size < 2:
        return 0, 0
    step = (counter[1:].astype(np.int16) - counter[:-1]) & 0xF
    repeats = int(np.count_nonzero(step == 0))
    jumps = int(np.count_nonzero(step > 1))
    return repeats, jumps


# --------------------------------------------------------------------------------------------
# Decoding


@dataclasses.dataclass(frozen=True)
class _SignalPlan:
    name: str
    start: int
    length: int
    signed: bool
    scale: int | float
    offset: int | float


@dataclasses.dataclass(frozen=True)
class _MessagePlan:
    name: str
    key: int
    length: int
    fast: tuple[_SignalPlan, ...]
    slow: tuple[str, ...]  # signal names cantools decodes frame by frame
    columns: tuple[str, ...]  # every signal, DBC order
    crc: str | None
    counter: str | None
    message: Any  # cantools Message


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _plan(msg: Any) -> _MessagePlan:
    fast: list[_SignalPlan] = []
    slow: list[str] = []
    multiplexed = msg.is_multiplexed()
    for sig in msg.signals:
        conv = sig.conversion
        ok = (
            not multiplexed
            and sig.byte_order == "little_endian"
            and not sig.is_float
            and not conv.is_float
            and sig.start + sig.length <= 64
            and 1 <= sig.length <= 63
            and (_is_int(conv.scale) or isinstance(conv.scale, float))
            and (_is_int(conv.offset) or isinstance(conv.offset, float))
        )
        if ok:
            fast.append(
                _SignalPlan(sig.name, sig.start, sig.length, sig.is_signed, conv.scale, conv.offset)
            )
        else:
            slow.append(sig.name)
    low = msg.name.lower()
    names = {s.name: s for s in msg.signals}
    crc = names.get(f"{low}_crc")
    ctr = names.get(f"{low}_counter")
    crc_ok = crc is not None and (crc.start, crc.length, crc.byte_order) == (0, 8, "little_endian")
    ctr_ok = ctr is not None and (ctr.start, ctr.length, ctr.byte_order) == (8, 4, "little_endian")
    return _MessagePlan(
        name=msg.name,
        key=msg.frame_id | (int(msg.is_extended_frame) << 31),
        length=msg.length,
        fast=tuple(fast),
        slow=tuple(slow),
        columns=tuple(s.name for s in msg.signals),
        crc=crc.name if crc_ok and msg.length == 8 else None,
        counter=ctr.name if ctr_ok else None,
        message=msg,
    )


def _extract(w: np.ndarray, sp: _SignalPlan) -> np.ndarray:
    """Physical values of one Intel-order signal from payload words, as cantools computes them."""
    raw = (w >> np.uint64(sp.start)) & np.uint64((1 << sp.length) - 1)
    val = raw.view(np.int64)  # < 2**63: same values
    if sp.signed:
        sign = np.int64(1 << (sp.length - 1))
        val = (val ^ sign) - sign
    scale, offset = sp.scale, sp.offset
    if _is_int(scale):
        prod = val * scale if scale != 1 else val
    else:
        prod = val.astype(np.float64) * scale
    if _is_int(offset) and prod.dtype.kind == "i":
        return prod + offset if offset else prod
    return prod.astype(np.float64, copy=False) + float(offset) if offset else prod


def _load_db(db: Any) -> Any:
    if isinstance(db, (str, Path)):
        from hil.can.codec import load_dbc

        return load_dbc(db)
    return db


def decode_frames(frames: Frames, db: Any, *, check_e2e: bool = True) -> DecodedLog:
    """Decode every frame of a known message into per-message tables (index ``t_s``).

    ``db`` is a cantools database or a DBC path. Frames with ids not in the DBC and frames
    shorter than their message are counted (with the first line) and skipped. With
    ``check_e2e`` each message with ``<msg>_crc`` / ``<msg>_counter`` signals gets its CRC and
    alive counter checked over all its frames (per channel, in file order).
    """
    db = _load_db(db)
    problems = dataclasses.replace(frames.problems)
    n = len(frames)
    plans = [_plan(m) for m in db.messages]
    n_msg = len(plans)
    # message index of every frame (n_msg: not in the DBC)
    if n and not frames.extended.any() and int(frames.can_id.max()) < 2048:
        lut = np.full(2048, n_msg, np.uint16)
        for i, p in enumerate(plans):
            if p.key < 2048:
                lut[p.key] = i
        code = lut[frames.can_id]
    else:
        key = frames.can_id.astype(np.uint32) | (frames.extended.astype(np.uint32) << np.uint32(31))
        known = np.array(sorted(p.key for p in plans), np.uint32)
        pos = np.minimum(np.searchsorted(known, key), max(known.size - 1, 0))
        rank = {k: i for i, k in enumerate(p.key for p in plans)}
        to_plan = np.array([rank[int(k)] for k in known] + [n_msg], np.uint16)
        hit = known[pos] == key if known.size else np.zeros(n, bool)
        code = np.where(hit, to_plan[pos], n_msg).astype(np.uint16)
    # one stable (radix) sort groups the frames of each message, each group in file order
    order = np.argsort(code, kind="stable")
    bounds = np.concatenate([[0], np.cumsum(np.bincount(code, minlength=n_msg + 1))])
    if bounds[n_msg + 1] > bounds[n_msg]:
        problems.unknown_id_frames = int(bounds[n_msg + 1] - bounds[n_msg])
        problems.first_unknown_id_line = int(frames.line[order[bounds[n_msg]]])
    words = frames.data.view("<u8").reshape(n)[order] if n else np.zeros(0, np.uint64)
    t_sorted = frames.t_s[order]
    dlc_sorted = frames.dlc[order]
    one_channel = not n or bool((frames.channel == frames.channel[0]).all())

    tables: dict[str, pd.DataFrame] = {}
    e2e: dict[str, dict[str, int]] = {}
    short_first: list[int] = []
    for i, plan in enumerate(plans):
        lo, hi = int(bounds[i]), int(bounds[i + 1])
        idx: np.ndarray | None = None  # frame indices, only built when needed
        w, t = words[lo:hi], t_sorted[lo:hi]
        short = dlc_sorted[lo:hi] < plan.length
        if short.any():
            idx = order[lo:hi]
            problems.short_frames += int(short.sum())
            short_first.append(int(frames.line[idx[np.argmax(short)]]))
            keep = ~short
            idx, w, t = idx[keep], w[keep], t[keep]
        cols: dict[str, np.ndarray] = {sp.name: _extract(w, sp) for sp in plan.fast}
        if plan.slow:
            if idx is None:
                idx = order[lo:hi]
            slow_cols, ok = _decode_slow(frames, idx, plan, problems)
            if not ok.all():
                idx, w, t = idx[ok], w[ok], t[ok]
                cols = {k: v[ok] for k, v in cols.items()}
            cols.update(slow_cols)
        tables[plan.name] = pd.DataFrame(
            {c: cols[c] for c in plan.columns}, index=pd.Index(t, name="t_s"), copy=False
        )
        if check_e2e and (plan.crc or plan.counter):
            if one_channel:
                chan = None
            else:
                chan = frames.channel[order[lo:hi] if idx is None else idx]
            e2e[plan.name] = _check_e2e(plan, w, chan)
    if short_first:
        problems.first_short_line = min(short_first)
    return DecodedLog(
        tables=tables,
        e2e=e2e,
        problems=problems,
        frames=n,
        duration_s=frames.duration_s,
    )


def _check_e2e(plan: _MessagePlan, w: np.ndarray, chan: np.ndarray | None) -> dict[str, int]:
    out = {"frames": int(w.size), "crc_errors": 0, "counter_errors": 0}
    if plan.crc and w.size:
        crc = _payload_crc(plan.key & 0x7FFFFFFF).of(w)
        out["crc_errors"] = int(np.count_nonzero(crc != (w & np.uint64(0xFF)).astype(np.uint8)))
    if plan.counter:
        ctr = ((w >> np.uint64(8)) & np.uint64(0xF)).astype(np.uint8)
        repeats = jumps = 0
        if chan is None:
            repeats, jumps = _counter_errors(ctr)
        else:
            for c in np.unique(chan):
                r, j = _counter_errors(ctr[chan == c])
                repeats, jumps = repeats + r, jumps + j
        out["counter_errors"] = repeats + jumps
        out["counter_repeats"] = repeats
        out["counter_jumps"] = jumps
    return out


_CRC_CACHE: dict[int, _PayloadCrc] = {}


def _payload_crc(frame_id: int) -> _PayloadCrc:
    crc = _CRC_CACHE.get(frame_id)
    if crc is None:
        crc = _CRC_CACHE[frame_id] = _PayloadCrc.for_frame_id(frame_id)
    return crc


def _decode_slow(
    frames: Frames, idx: np.ndarray, plan: _MessagePlan, problems: Problems
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Decode the signals of ``plan.slow`` with cantools, frame by frame (multiplexed, big-endian,
    float); signals a frame does not carry (multiplexing) are NaN; undecodable frames dropped."""
    msg = plan.message
    values: dict[str, list[Any]] = {name: [] for name in plan.slow}
    keep = np.ones(idx.size, bool)
    for j, i in enumerate(idx):
        raw = frames.data[i, : frames.dlc[i]].tobytes()
        try:
            dec = msg.decode(raw, decode_choices=False, scaling=True)
        except Exception:  # cantools raises DecodeError and others for a bad payload
            keep[j] = False
            problems.decode_errors += 1
            line = int(frames.line[i])
            if problems.first_decode_error_line is None or line < problems.first_decode_error_line:
                problems.first_decode_error_line = line
            continue
        for name in plan.slow:
            values[name].append(dec.get(name, np.nan))
    cols = {}
    for name, vals in values.items():
        arr = np.asarray(vals)
        if arr.dtype == object:
            arr = arr.astype(np.float64)
        cols[name] = arr
    return cols, keep


def decode_log(path: str | Path, db: Any = None, *, check_e2e: bool = True) -> DecodedLog:
    """``read_frames`` then ``decode_frames`` (``db`` None: the project DBC)."""
    if db is None:
        from hil.can.codec import load_dbc

        db = load_dbc()
    return decode_frames(read_frames(path), _load_db(db), check_e2e=check_e2e)
