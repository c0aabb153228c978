"""Shared, cached offline runs for the tests (each configuration simulated once per session)."""

from __future__ import annotations

import itertools
import threading
import time
from functools import cache

from hil.can.bus import open_bus
from hil.rig.nodes import PeerLost, PlantNode, Stopped, VcuNode
from hil.sim.config import RunConfig, load_config
from hil.sim.offline import SimResult, simulate, single_config, with_strategy

CYCLES = ("nedc", "wltc")
DUAL_STRATEGIES = ("even", "rule", "pso", "anlpso", "anlpso_bounds", "optimal", "table")


@cache
def base_config(cycle: str = "nedc", regen: bool = True) -> RunConfig:
    """The default vehicle on one cycle."""
    return load_config(overrides={"cycle.name": cycle, "vcu.regen": regen})


@cache
def run(cycle: str, strategy: str, seed: int = 0, regen: bool = True) -> SimResult:
    """One cached offline run; ``strategy='single'`` is the single-motor powertrain."""
    cfg = base_config(cycle, regen)
    if strategy == "single":
        return simulate(single_config(cfg))
    return simulate(with_strategy(cfg, strategy, seed=seed))


_ids = itertools.count()


def run_pair(cfg, *, plant_kw=None, vcu_kw=None, max_steps=None, clock="lockstep"):
    """VCU in a thread, plant in this thread, on a fresh virtual channel."""
    ch = f"virtual:test{next(_ids)}-{time.monotonic_ns()}"
    vbus, pbus = open_bus(ch), open_bus(ch)
    vcu = VcuNode(cfg, vbus, clock=clock, **(vcu_kw or {}))
    rep: dict = {}

    def serve() -> None:
        try:
            rep.update(vcu.run())
        except PeerLost as exc:
            rep["error"] = str(exc)
        except Stopped as exc:  # the test stopped the VCU on purpose
            rep["stopped"] = str(exc)

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    plant = PlantNode(cfg, pbus, clock=clock, max_steps=max_steps, **(plant_kw or {}))
    try:
        trace, summary = plant.run()
    finally:
        t.join(timeout=20)
        vbus.shutdown()
        pbus.shutdown()
    return trace, summary, rep, plant
