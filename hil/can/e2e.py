"""The E2E fields of every project frame: CRC-8 SAE J1850 in byte 0, a 4-bit alive counter in byte 1.

One implementation for everything that writes or checks them: the codec frame by frame (Python
ints, :data:`CRC8_TABLE`) and the log decoder over whole arrays of frames (numpy,
:func:`crc8_j1850_rows` and :class:`PayloadCrc`). The convention (docs/architecture.md): the CRC
is AUTOSAR ``Crc_CalculateCRC8`` (poly 0x1D, init 0xFF, xor-out 0xFF, no reflection) over the data
id (the frame id, 2 bytes little-endian) then payload bytes 1..7; the counter advances by 1 mod 16
per frame of a message.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from typing import Any

import numpy as np

__all__ = [
    "COUNTER_LAYOUT",
    "COUNTER_MASK",
    "COUNTER_MODULO",
    "CRC8_INIT",
    "CRC8_POLY",
    "CRC8_TABLE",
    "CRC8_XOR_OUT",
    "CRC_LAYOUT",
    "FRAME_LENGTH",
    "PayloadCrc",
    "counter_errors",
    "crc8_j1850",
    "crc8_j1850_rows",
    "crc8_register",
    "crc_after_data_id",
    "e2e_crc",
    "e2e_signals",
    "frame_crc",
    "payload_crc",
]

#: Bytes of an E2E-protected frame (the CRC covers bytes 1..7).
FRAME_LENGTH = 8
CRC8_POLY = 0x1D
CRC8_INIT = 0xFF
CRC8_XOR_OUT = 0xFF
#: The alive counter counts 0..15 and wraps.
COUNTER_MODULO = 16
COUNTER_MASK = COUNTER_MODULO - 1
#: (start bit, length, byte order) of ``<msg>_crc`` and ``<msg>_counter``, as cantools names them.
CRC_LAYOUT = (0, 8, "little_endian")
COUNTER_LAYOUT = (8, 4, "little_endian")


# --------------------------------------------------------------------------------------------
# CRC-8, one byte at a time


def _make_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


#: CRC-8 register update: ``crc = CRC8_TABLE[crc ^ byte]`` (a tuple: fastest to index in Python).
CRC8_TABLE = _make_table(CRC8_POLY)
_CRC8_NP = np.array(CRC8_TABLE, np.uint8)


def crc8_register(init: int, data: Iterable[int]) -> int:
    """The CRC-8 register after ``data`` starting from ``init``, without the final xor."""
    table = CRC8_TABLE
    crc = init
    for b in data:
        crc = table[crc ^ b]
    return crc


def crc8_j1850(data: bytes) -> int:
    """CRC-8 SAE J1850 of ``data`` as AUTOSAR ``Crc_CalculateCRC8`` (``b"123456789"`` -> 0x4B)."""
    return crc8_register(CRC8_INIT, data) ^ CRC8_XOR_OUT


def crc_after_data_id(frame_id: int) -> int:
    """The CRC register after the 16-bit data id (little-endian), before the payload bytes."""
    return crc8_register(CRC8_INIT, (frame_id & 0xFF, (frame_id >> 8) & 0xFF))


def frame_crc(seed: int, data: bytes | bytearray) -> int:
    """E2E CRC of an 8-byte frame from ``seed = crc_after_data_id(frame id)``: bytes 1..7."""
    table = CRC8_TABLE
    crc = seed
    for i in range(1, FRAME_LENGTH):
        crc = table[crc ^ data[i]]
    return crc ^ CRC8_XOR_OUT


def e2e_crc(frame_id: int, data: bytes) -> int:
    """E2E CRC of a frame: CRC-8 over the data id (= frame id, 2 bytes LE) then bytes 1..7."""
    return crc8_register(crc_after_data_id(frame_id), bytes(data[1:FRAME_LENGTH])) ^ CRC8_XOR_OUT


# --------------------------------------------------------------------------------------------
# CRC-8 over many frames at once (numpy)


def crc8_j1850_rows(rows: np.ndarray) -> np.ndarray:
    """CRC-8 SAE J1850 (AUTOSAR ``Crc_CalculateCRC8``) of every row of a uint8 matrix."""
    rows = np.asarray(rows, np.uint8)
    crc = np.full(rows.shape[0], CRC8_INIT, np.uint8)
    for k in range(rows.shape[1]):
        crc = _CRC8_NP[crc ^ rows[:, k]]
    return crc ^ np.uint8(CRC8_XOR_OUT)


@dataclasses.dataclass(frozen=True)
class PayloadCrc:
    """The E2E CRC of an 8-byte frame as an affine map: one lookup per pair of payload bytes.

    The CRC register update is linear over GF(2), so the CRC over (data id, bytes 1..7) is a
    constant (from the init value and the data id) xor one table per byte position; tables of
    byte pairs halve the lookups. Build with :func:`payload_crc` (cached per frame id).
    """

    const: int
    pair12: np.ndarray  # index b1 | b2 << 8
    pair34: np.ndarray
    pair56: np.ndarray
    single7: np.ndarray

    @classmethod
    def for_frame_id(cls, frame_id: int) -> PayloadCrc:
        """The map of the frame id ``frame_id`` (its data id)."""
        const = crc8_register(crc_after_data_id(frame_id), [0] * 7) ^ CRC8_XOR_OUT
        pos = []
        for k in range(7):
            pos.append(
                np.array(
                    [crc8_register(0, [0] * k + [b] + [0] * (6 - k)) for b in range(256)],
                    np.uint8,
                )
            )

        def pair(i: int, j: int) -> np.ndarray:
            return (pos[i][None, :] ^ pos[j][:, None]).ravel()

        return cls(const, pair(0, 1), pair(2, 3), pair(4, 5), pos[6])

    def of(self, w: np.ndarray) -> np.ndarray:
        """CRC (uint8) of each frame given its payload as a little-endian uint64."""
        wi = w.view(np.int64)  # signed view: the shifted, masked values index without a cast
        crc = self.pair12[(wi >> 8) & 0xFFFF]
        crc ^= self.pair34[(wi >> 24) & 0xFFFF]
        crc ^= self.pair56[(wi >> 40) & 0xFFFF]
        crc ^= self.single7[(wi >> 56) & 0xFF]
        crc ^= np.uint8(self.const)
        return crc


_PAYLOAD_CRCS: dict[int, PayloadCrc] = {}


def payload_crc(frame_id: int) -> PayloadCrc:
    """The vectorised E2E CRC of frame id ``frame_id`` (built once per id, then cached)."""
    crc = _PAYLOAD_CRCS.get(frame_id)
    if crc is None:
        crc = _PAYLOAD_CRCS[frame_id] = PayloadCrc.for_frame_id(frame_id)
    return crc


# --------------------------------------------------------------------------------------------
# Alive counter and where the fields sit


def counter_errors(counter: np.ndarray) -> tuple[int, int]:
    """(repeats, jumps) of a 4-bit alive counter that should advance by 1 mod 16 per frame.

    A step of 0 is a repeat (a stuck sender), a step of 2..15 a jump (frames lost); the same
    rule ``codec.Receiver`` applies frame by frame.
    """
    if counter.size < 2:
        return 0, 0
    step = (counter[1:].astype(np.int16) - counter[:-1]) & COUNTER_MASK
    repeats = int(np.count_nonzero(step == 0))
    jumps = int(np.count_nonzero(step > 1))
    return repeats, jumps


def e2e_signals(msg: Any) -> tuple[str | None, str | None]:
    """Names of a cantools message's ``<msg>_crc`` and ``<msg>_counter`` signals.

    Each is None when the message has no such signal or has it elsewhere than
    :data:`CRC_LAYOUT` / :data:`COUNTER_LAYOUT`.
    """
    low = msg.name.lower()
    by_name = {s.name: s for s in msg.signals}
    out: list[str | None] = []
    for name, layout in ((f"{low}_crc", CRC_LAYOUT), (f"{low}_counter", COUNTER_LAYOUT)):
        sig = by_name.get(name)
        ok = sig is not None and (sig.start, sig.length, sig.byte_order) == layout
        out.append(name if ok else None)
    return out[0], out[1]
