"""The E2E layer around cantools: alive counters, CRC-8 (SAE J1850), timeouts and clamping.

Every message of ``dbc/dual_ev.dbc`` carries ``<msg>_crc`` in byte 0 and ``<msg>_counter`` in the
low nibble of byte 1 (docs/architecture.md). cantools parses the DBC and does not fill counters or
CRCs; this module does, on send (:class:`Encoder`), and checks them plus freshness on receipt
(:class:`Receiver`). The CRC and counter rules are :mod:`hil.can.e2e`'s. Per-message metadata is
compiled once per object (:mod:`hil.can.layout`): Intel integer signals are packed with
precompiled shifts, bit for bit as cantools' ``Message.encode``/``decode`` would (tested), other
layouts go through cantools; the per-frame paths do no DBC look-ups by name.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import typing
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import can
import cantools
import cantools.database

import dbc
from hil.can.e2e import (
    COUNTER_MASK,
    COUNTER_MODULO,
    FRAME_LENGTH,
    crc8_j1850,
    crc_after_data_id,
    e2e_crc,
    frame_crc,
)
from hil.can.layout import MessageLayout, SignalLayout
from hil.can.supervision import E2EParams, E2EState, FrameStatus, MessageSupervisor
from hil.errors import HilError

__all__ = [
    "Encoder",
    "MessageStats",
    "Receiver",
    "ReceiverStats",
    "crc8_j1850",
    "e2e_crc",
    "fill_dataclass",
    "load_dbc",
    "messages_for_fields",
    "signals_of",
]

DEFAULT_TIMEOUT_CYCLES = 5.0

# --------------------------------------------------------------------------------------------
# DBC loading


_DBC_CACHE: dict[tuple[str, int], cantools.database.Database] = {}


def load_dbc(path: str | Path | None = None) -> cantools.database.Database:
    """Load a DBC strictly (default: the project's ``dbc/dual_ev.dbc``); cached per file version."""
    p = Path(path) if path is not None else dbc.default_dbc_path()
    try:
        mtime = p.stat().st_mtime_ns
    except OSError as exc:
        raise HilError(f"DBC file {p} not found ({exc.strerror})") from None
    key = (str(p.resolve()), mtime)
    cached = _DBC_CACHE.get(key)
    if cached is not None:
        return cached
    try:
        db = cantools.database.load_file(str(p), database_format="dbc", strict=True)
    except Exception as exc:  # cantools raises many types for a malformed file
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise HilError(f"DBC file {p} is malformed: {first}") from None
    if not isinstance(db, cantools.database.Database):
        raise HilError(f"DBC file {p} is not a CAN database")
    _DBC_CACHE[key] = db
    return db


# --------------------------------------------------------------------------------------------
# Per-message metadata, compiled once


@dataclass(slots=True)
class _MessageMeta:
    name: str
    frame_id: int
    message: Any  # cantools.database.Message
    layout: MessageLayout
    senders: tuple[str, ...]
    crc_signal: str
    counter_signal: str
    cycle_s: float
    crc_seed: int
    payload: tuple[SignalLayout, ...]  # every signal except crc/counter
    fast: bool  # all signals fit a word: packed here rather than by cantools


def _compile(db: cantools.database.Database) -> dict[str, _MessageMeta]:
    """Check the E2E conventions of every message and cache what the per-frame paths need."""
    metas: dict[str, _MessageMeta] = {}
    for msg in db.messages:
        low = msg.name.lower()
        layout = MessageLayout.of(msg)
        if layout.crc_signal is None:
            raise HilError(f"DBC message {msg.name}: expected signal {low}_crc as 0|8@1+ (byte 0)")
        if layout.counter_signal is None:
            raise HilError(f"DBC message {msg.name}: expected signal {low}_counter as 8|4@1+")
        if msg.length != FRAME_LENGTH or msg.is_extended_frame or msg.is_multiplexed():
            raise HilError(
                f"DBC message {msg.name}: expected a standard-id, 8-byte, non-multiplexed frame"
            )
        if not msg.cycle_time:
            raise HilError(f"DBC message {msg.name}: GenMsgCycleTime missing or 0")
        metas[msg.name] = _MessageMeta(
            name=msg.name,
            frame_id=msg.frame_id,
            message=msg,
            layout=layout,
            senders=tuple(msg.senders),
            crc_signal=layout.crc_signal,
            counter_signal=layout.counter_signal,
            cycle_s=msg.cycle_time / 1000.0,
            crc_seed=crc_after_data_id(msg.frame_id),
            payload=layout.payload,
            fast=not layout.slow,
        )
    return metas


def _resolve_db(db: cantools.database.Database | str | Path | None) -> cantools.database.Database:
    if db is None or isinstance(db, str | Path):
        return load_dbc(db)
    return db


# --------------------------------------------------------------------------------------------
# Encoder


class Encoder:
    """Encodes frames with alive counter and CRC; out-of-range values are clamped and counted.

    One per sending process (or per node): the counters are per message of this object.
    ``node`` restricts encoding to the messages that node sends.
    """

    def __init__(
        self,
        db: cantools.database.Database | str | Path | None = None,
        node: str | None = None,
    ) -> None:
        self.db = _resolve_db(db)
        metas = _compile(self.db)
        if node is not None:
            if node not in {n.name for n in self.db.nodes}:
                names = ", ".join(n.name for n in self.db.nodes)
                raise HilError(f"Encoder node {node!r} is not a DBC node (expected one of {names})")
            metas = {k: m for k, m in metas.items() if node in m.senders}
        self.node = node
        self._metas = metas
        self._counters: dict[str, int] = dict.fromkeys(metas, 0)
        #: per signal, how many times a value was clamped into its range (NaN included)
        self.clamped: dict[str, int] = {}
        self.sent: dict[str, int] = dict.fromkeys(metas, 0)

    @property
    def message_names(self) -> list[str]:
        """Names of the messages this encoder may send."""
        return list(self._metas)

    @property
    def clamp_count(self) -> int:
        """Total number of clamped values since construction."""
        return sum(self.clamped.values())

    def frame_id(self, message_name: str) -> int:
        """Frame id of ``message_name``."""
        return self._meta(message_name).frame_id

    def layout(self, message_name: str) -> MessageLayout:
        """The compiled signals of ``message_name``; its ``decode`` undoes :meth:`encode`."""
        return self._meta(message_name).layout

    def _meta(self, message_name: str) -> _MessageMeta:
        meta = self._metas.get(message_name)
        if meta is None:
            who = f" sent by {self.node}" if self.node else ""
            raise HilError(
                f"unknown message {message_name!r}: expected one{who} of {', '.join(self._metas)}"
            )
        return meta

    def encode(
        self, message_name: str, values: Mapping[str, float], *, counter: int | None = None
    ) -> can.Message:
        """Frame for ``message_name`` from physical ``values`` (extra keys ignored).

        Fills the alive counter (+1 mod 16 per send; ``counter`` forces a value, for fault
        injection) and the CRC. Missing signals raise HilError; out-of-range or NaN values are
        clamped into the signal's range and counted in :attr:`clamped`.
        """
        meta = self._metas.get(message_name)
        if meta is None:
            meta = self._meta(message_name)  # raises
        word = 0
        out: dict[str, float] = {}
        for s in meta.payload:
            try:
                v = values[s.name]
            except KeyError:
                raise HilError(
                    f"encode {message_name}: missing signal {s.name!r} "
                    f"(expected {', '.join(p.name for p in meta.payload)})"
                ) from None
            if not (s.minimum <= v <= s.maximum):  # also catches NaN, which becomes 0
                if v < s.minimum:
                    v = s.minimum
                elif v > s.maximum:
                    v = s.maximum
                else:
                    v = min(max(0.0, s.minimum), s.maximum)
                self.clamped[s.name] = self.clamped.get(s.name, 0) + 1
            if not meta.fast:
                out[s.name] = v
                continue
            # the same rounding as cantools' conversions
            if s.identity:
                raw = round(v)
            elif s.int_scale:
                x = v - s.offset
                q, r = divmod(x, s.scale)
                raw = round(q if r == 0 else x / s.scale)
            else:
                raw = round((v - s.offset) / s.scale)
            if raw > s.raw_max:
                raw = s.raw_max
            elif raw < s.raw_min:
                raw = s.raw_min
            word |= (raw & s.mask) << s.start
        if counter is None:  # advanced only once the values are known to be complete
            ctr = self._counters[message_name]
            self._counters[message_name] = (ctr + 1) % COUNTER_MODULO
        else:
            ctr = int(counter) % COUNTER_MODULO
        if meta.fast:
            data = bytearray((word | ctr << 8).to_bytes(FRAME_LENGTH, "little"))
        else:
            out[meta.crc_signal] = 0
            out[meta.counter_signal] = ctr
            data = bytearray(meta.message.encode(out, scaling=True, padding=False, strict=False))
        data[0] = frame_crc(meta.crc_seed, data)
        self.sent[message_name] += 1
        return can.Message(
            arbitration_id=meta.frame_id,
            data=data,
            is_extended_id=False,
            is_rx=False,
            dlc=FRAME_LENGTH,
        )


# --------------------------------------------------------------------------------------------
# Receiver


@dataclass(slots=True)
class MessageStats:
    """Counts of one message at a receiver: frames by E2E check status, and periods."""

    accepted: int = 0  # OK and OK_SOME_LOST frames (their values are used)
    some_lost: int = 0  # accepted with a counter jump of 2..max_delta_counter
    crc_errors: int = 0
    repeated: int = 0  # same counter as the last valid frame (stale)
    wrong_sequence: int = 0  # counter jump beyond max_delta_counter
    wrong_length: int = 0
    out_of_range: int = 0  # a physical value outside the signal's DBC range
    timeouts: int = 0  # times the message timed out (no valid frame for timeout_cycles)
    invalid_periods: int = 0  # periods the E2E state machine said INVALID
    held_periods: int = 0  # periods without a new valid frame but still usable (held value)
    unusable_periods: int = 0  # periods the consumer had to take its safe state for it

    @property
    def counter_errors(self) -> int:
        """Repeated plus wrong-sequence frames."""
        return self.repeated + self.wrong_sequence

    @property
    def errors(self) -> int:
        """Every rejected frame plus timeouts."""
        return (self.crc_errors + self.counter_errors + self.wrong_length + self.out_of_range
                + self.timeouts)  # fmt: skip

    def to_dict(self) -> dict[str, int]:
        return {k: getattr(self, k) for k in self.__slots__}  # type: ignore[attr-defined]


@dataclass(slots=True)
class ReceiverStats:
    """Per-message counts and the frames a receiver ignored."""

    messages: dict[str, MessageStats] = field(default_factory=dict)
    unknown_id: int = 0  # id not in the DBC (or an extended id)
    wrong_length: int = 0  # known id, DLC not 8
    not_subscribed: int = 0  # known id, not one this receiver listens to
    non_data: int = 0  # remote and error frames

    def __getitem__(self, message_name: str) -> MessageStats:
        return self.messages[message_name]

    @property
    def total_errors(self) -> int:
        """All E2E errors and timeouts plus unknown-id and wrong-length frames."""
        return sum(m.errors for m in self.messages.values()) + self.unknown_id

    def summary(self) -> str:
        """One line: accepted frames, errors by kind, and the messages that had errors."""
        ms = self.messages.values()
        acc = sum(m.accepted for m in ms)
        lost = sum(m.some_lost for m in ms)
        crc = sum(m.crc_errors for m in ms)
        ctr = sum(m.counter_errors for m in ms)
        tmo = sum(m.timeouts for m in ms)
        rng = sum(m.out_of_range for m in ms)
        bad = [
            f"{n}({m.crc_errors}/{m.counter_errors}/{m.timeouts})"
            for n, m in self.messages.items()
            if m.errors
        ]
        line = (
            f"accepted {acc} ({lost} after a loss), crc {crc}, counter {ctr}, timeouts {tmo}, "
            f"out of range {rng}, unknown id {self.unknown_id}, wrong length {self.wrong_length}"
        )
        if bad:
            line += "; crc/counter/timeouts: " + " ".join(bad)
        return line


@dataclass(slots=True)
class _RxState:
    meta: _MessageMeta
    sup: MessageSupervisor
    stats: MessageStats
    ranges: tuple[tuple[str, float, float], ...]  # (signal, min, max) of the payload
    values: dict[str, float] = field(default_factory=dict)
    timed_out: bool = False  # a timeout was counted and no frame accepted since

    def note_timeout(self, now_s: float) -> bool:
        """Count a timeout once per outage; True if ``now_s`` is past the timeout."""
        last = self.sup.last_valid_s
        if last is None or now_s - last <= self.sup.timeout_s:
            return False
        if not self.timed_out:
            self.timed_out = True
            self.stats.timeouts += 1
        return True

    @property
    def last_ok_s(self) -> float | None:
        return self.sup.last_valid_s


def _narrower_than_bits(sig: Any) -> bool:
    """Whether a signal's DBC range is narrower than what its bits can carry, so a received
    value can be out of range (only those are checked per frame)."""
    if sig.minimum is None or sig.maximum is None:
        return False
    n = sig.length
    lo, hi = (-(1 << (n - 1)), (1 << (n - 1)) - 1) if sig.is_signed else (0, (1 << n) - 1)
    half = abs(sig.scale) / 2
    bit_lo, bit_hi = sorted((lo * sig.scale + sig.offset, hi * sig.scale + sig.offset))
    return sig.minimum > bit_lo + half or sig.maximum < bit_hi - half


class Receiver:
    """Decodes and supervises frames as AUTOSAR E2E profiles 1/2 do (hil.can.supervision).

    ``messages`` (default: all of the DBC) are the ones listened to. Each frame gets a profile
    check: CRC, length, the alive counter against the last valid one (OK, OK_SOME_LOST within
    ``e2e.max_delta_counter``, REPEATED, WRONG_SEQUENCE) and the DBC range of every signal; only
    OK and OK_SOME_LOST frames update the values. The consumer calls :meth:`tick` once per
    period; it steps each message's E2E state machine, and :meth:`usable` says whether a
    message's last valid value may still be used (VALID, held at most ``e2e.hold_periods``).
    """

    def __init__(
        self,
        db: cantools.database.Database | str | Path | None = None,
        messages: Iterable[str] | None = None,
        timeout_cycles: float = DEFAULT_TIMEOUT_CYCLES,
        e2e: E2EParams | None = None,
    ) -> None:
        if not timeout_cycles > 0:
            raise HilError(f"Receiver timeout_cycles must be > 0, got {timeout_cycles!r}")
        self.db = _resolve_db(db)
        metas = _compile(self.db)
        names = list(metas) if messages is None else list(messages)
        for n in names:
            if n not in metas:
                raise HilError(
                    f"Receiver: unknown message {n!r} (expected one of {', '.join(metas)})"
                )
        self.e2e = e2e if e2e is not None else E2EParams(timeout_cycles=float(timeout_cycles))
        self.timeout_cycles = self.e2e.timeout_cycles
        self.stats = ReceiverStats()
        self._states: dict[str, _RxState] = {}
        self._by_id: dict[int, _RxState] = {}
        self._known_ids = {m.frame_id for m in metas.values()}
        for n in names:
            meta = metas[n]
            msg = self.db.get_message_by_name(n)
            ranges = tuple(  # half a resolution of slack: the raw extremes decode inexactly
                (s.name, float(s.minimum) - s.scale / 2, float(s.maximum) + s.scale / 2)
                for s in msg.signals
                if _narrower_than_bits(s)
            )
            st = _RxState(meta, MessageSupervisor(self.e2e, meta.cycle_s), MessageStats(), ranges)
            self.stats.messages[n] = st.stats
            self._states[n] = st
            self._by_id[meta.frame_id] = st
        #: latest accepted physical value of every signal (crc/counter included)
        self.values: dict[str, float] = {}

    @property
    def message_names(self) -> list[str]:
        """Names of the messages this receiver listens to."""
        return list(self._states)

    def feed(self, msg: can.Message, now_s: float) -> str | None:
        """Check and decode one frame; the message name if accepted, else None. Never raises."""
        st = self._by_id.get(msg.arbitration_id)
        if st is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            stats = self.stats
            if msg.is_remote_frame or msg.is_error_frame:
                stats.non_data += 1
            elif msg.is_extended_id or msg.arbitration_id not in self._known_ids:
                stats.unknown_id += 1
            else:
                stats.not_subscribed += 1
            return None
        data = msg.data
        if msg.dlc != FRAME_LENGTH or len(data) != FRAME_LENGTH:
            self.stats.wrong_length += 1
            st.stats.wrong_length += 1
            st.sup.frame(now_s, error=FrameStatus.WRONG_LENGTH)
            return None
        if frame_crc(st.meta.crc_seed, data) != data[0]:
            st.stats.crc_errors += 1
            st.sup.frame(now_s, error=FrameStatus.CRC_ERROR)
            return None
        try:
            decoded = st.meta.layout.decode(data)
        except Exception:  # cannot happen for a well-formed DBC; never crash the loop
            st.stats.crc_errors += 1
            st.sup.frame(now_s, error=FrameStatus.CRC_ERROR)
            return None
        for name, lo, hi in st.ranges:
            v = decoded[name]
            if not lo <= v <= hi:
                st.stats.out_of_range += 1
                st.sup.frame(now_s, error=FrameStatus.OUT_OF_RANGE)
                return None
        st.note_timeout(now_s)  # a gap noticed here rather than by a tick
        status = st.sup.frame(now_s, counter=data[1] & COUNTER_MASK)
        if status is FrameStatus.OK or status is FrameStatus.OK_SOME_LOST:
            st.timed_out = False
            if status is FrameStatus.OK_SOME_LOST:
                st.stats.some_lost += 1
            st.stats.accepted += 1
            st.values = decoded
            self.values.update(decoded)
            return st.meta.name
        if status is FrameStatus.REPEATED:
            st.stats.repeated += 1
        else:
            st.stats.wrong_sequence += 1
        return None

    def tick(self, now_s: float, names: Iterable[str] | None = None) -> None:
        """Close the consumer's period at ``now_s`` for ``names`` (default: every message):
        each message's E2E state machine steps on what arrived since the last tick."""
        states = self._states.values() if names is None else [self._state(n) for n in names]
        for st in states:
            st.sup.tick(now_s)
            st.note_timeout(now_s)
            s = st.stats
            if st.sup.state is E2EState.INVALID:
                s.invalid_periods += 1
            if st.sup.state is not E2EState.NODATA:
                if not st.sup.usable():
                    s.unusable_periods += 1
                elif st.sup.periods_since_valid > 0:
                    s.held_periods += 1

    def usable(self, message_name: str) -> bool:
        """Whether ``message_name``'s last valid value may be used after the last tick."""
        return self._state(message_name).sup.usable()

    def held(self, message_name: str) -> bool:
        """Usable, but on a held value (no new valid frame in the last period)."""
        sup = self._state(message_name).sup
        return sup.usable() and sup.periods_since_valid > 0

    def e2e_state(self, message_name: str) -> E2EState:
        """The message's E2E state machine state."""
        return self._state(message_name).sup.state

    def period_status(self, message_name: str) -> FrameStatus:
        """The status of the message's last closed period."""
        return self._state(message_name).sup.last_status

    def _state(self, message_name: str) -> _RxState:
        st = self._states.get(message_name)
        if st is None:
            raise HilError(
                f"Receiver: not listening to {message_name!r} (expected one of {', '.join(self._states)})"
            )
        return st

    def fresh(self, message_name: str, now_s: float) -> bool:
        """True if a valid ``message_name`` frame arrived within its timeout before ``now_s``."""
        st = self._state(message_name)
        if st.last_ok_s is None:
            return False
        return not st.note_timeout(now_s)

    def all_fresh(self, names: Iterable[str], now_s: float) -> bool:
        """True if every message in ``names`` is fresh (each stale one counts its timeout)."""
        ok = True
        for n in names:
            ok = self.fresh(n, now_s) and ok
        return ok

    def message_values(self, message_name: str) -> dict[str, float]:
        """Latest accepted physical values of one message (empty before the first)."""
        return self._state(message_name).values

    def last_time(self, message_name: str) -> float | None:
        """``now_s`` of the last accepted ``message_name`` frame, None before the first."""
        return self._state(message_name).last_ok_s

    def summary(self) -> str:
        """One-line statistics (see :meth:`ReceiverStats.summary`)."""
        return self.stats.summary()


# --------------------------------------------------------------------------------------------
# Dataclass <-> signals, by field name


T = TypeVar("T")

_CONVERTERS: dict[type, list[tuple[str, Callable[[Any], Any], bool]]] = {}


def _to_bool(v: Any) -> bool:
    return bool(v) and not (isinstance(v, float) and math.isnan(v))


def _converter(tp: Any) -> Callable[[Any], Any]:
    if tp is bool:
        return _to_bool
    if isinstance(tp, type) and issubclass(tp, int):  # int and IntEnum
        return lambda v: tp(round(v)) if tp is int else tp(int(round(v)))
    if tp is float:
        return float
    return lambda v: v


def _fields_of(cls: type) -> list[tuple[str, Callable[[Any], Any], bool]]:
    conv = _CONVERTERS.get(cls)
    if conv is None:
        if not dataclasses.is_dataclass(cls):
            raise HilError(f"{cls!r} is not a dataclass")
        hints = typing.get_type_hints(cls)
        conv = []
        for f in dataclasses.fields(cls):
            has_default = (
                f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
            )
            conv.append((f.name, _converter(hints.get(f.name)), has_default))
        _CONVERTERS[cls] = conv
    return conv


def fill_dataclass(cls: type[T], values: Mapping[str, float], **extra: Any) -> T:
    """Build ``cls`` from signal ``values`` by field name; ``extra`` overrides or adds fields.

    int and bool fields are converted; a field with a default may be absent; a missing field
    without a default raises HilError naming it.
    """
    kwargs: dict[str, Any] = {}
    for name, conv, has_default in _fields_of(cls):
        if name in extra:
            kwargs[name] = extra[name]
        elif name in values:
            kwargs[name] = conv(values[name])
        elif not has_default:
            raise HilError(f"{cls.__name__}: no value for field {name!r} (no such signal received)")
    return cls(**kwargs)


def messages_for_fields(db: cantools.database.Database, cls: type) -> dict[str, list[str]]:
    """Which DBC message carries which fields of ``cls`` (fields that are no signal are left out)."""
    where: dict[str, str] = {}
    for msg in db.messages:
        for s in msg.signals:
            where.setdefault(s.name, msg.name)
    out: dict[str, list[str]] = {}
    for name, _, _ in _fields_of(cls):
        if name in where:
            out.setdefault(where[name], []).append(name)
    return out


def signals_of(obj: Any) -> dict[str, float]:
    """A dataclass instance as ``{field name: value}``; bools and enums become ints."""
    if not dataclasses.is_dataclass(obj) or isinstance(obj, type):
        raise HilError(f"signals_of expects a dataclass instance, got {type(obj).__name__}")
    out: dict[str, float] = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, bool | enum.Enum):
            v = int(v.value) if isinstance(v, enum.Enum) else int(v)
        out[f.name] = v
    return out
