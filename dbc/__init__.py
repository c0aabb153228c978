"""The CAN database of the dual-motor EV network (package data: ``dual_ev.dbc``)."""

from importlib.resources import files
from pathlib import Path


def default_dbc_path() -> Path:
    """Path of the project's DBC file, the one source of truth for frames and signals."""
    return Path(str(files(__name__) / "dual_ev.dbc"))
