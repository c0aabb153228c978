"""The harness: buses, DBC codec, processes and clocks, record/replay, rerun, dyno data, CLI.

``hil`` is the only package that touches a bus, a file, a clock or a process; ``plant`` and
``vcu_sim`` stay pure models and logic.
"""

__version__ = "0.1.0"
