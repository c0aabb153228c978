"""CAN log formats by file suffix: which ones hil reads and how, which ones a Recorder writes.

The one table of suffixes for the log reader (:mod:`hil.logs.candump`), the recorder
(:mod:`hil.logs.recording`), ``hil decode`` and the dyno loader, in the manner of python-can's
``MESSAGE_READERS`` / ``MESSAGE_WRITERS`` (which name the python-can classes behind them).
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

__all__ = [
    "CANDUMP",
    "CANDUMP_SUFFIX",
    "CAN_ONLY_SUFFIXES",
    "LOGREADER",
    "LOGREADER_SUFFIXES",
    "MESSAGE_READERS",
    "READ_SUFFIXES",
    "WRITE_SUFFIXES",
]

#: Read by hil's vectorised candump parser (``hil.logs.candump.parse_candump``).
CANDUMP = "candump"
#: Read frame by frame through python-can's ``can.LogReader``.
LOGREADER = "can.LogReader"

#: Suffix -> how ``read_frames`` reads a file with it.
MESSAGE_READERS: Mapping[str, str] = MappingProxyType(
    {
        ".log": CANDUMP,
        ".asc": LOGREADER,
        ".blf": LOGREADER,
        ".csv": LOGREADER,
        ".trc": LOGREADER,
        ".mf4": LOGREADER,
    }
)
#: Every suffix ``read_frames`` reads.
READ_SUFFIXES = tuple(MESSAGE_READERS)
#: The candump suffix (``candump -L`` and python-can's ``CanutilsLogWriter``).
CANDUMP_SUFFIX = ".log"
#: The suffixes read through ``can.LogReader``.
LOGREADER_SUFFIXES = tuple(s for s, how in MESSAGE_READERS.items() if how == LOGREADER)
#: Read suffixes that name nothing but a CAN log (``.csv`` is also any other table).
CAN_ONLY_SUFFIXES = tuple(s for s in READ_SUFFIXES if s != ".csv")

#: Suffixes a Recorder writes (python-can's writer for each), the first is the default.
WRITE_SUFFIXES = (".log", ".asc", ".blf", ".csv", ".trc", ".mf4")
