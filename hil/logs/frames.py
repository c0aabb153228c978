"""The containers of a read CAN log: its frames as flat numpy arrays, and what could not be read.

Shared by the reader (:mod:`hil.logs.candump`), the decoder (:mod:`hil.logs.decode`) and replay.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Frames", "Problems"]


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
