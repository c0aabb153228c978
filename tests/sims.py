"""Shared, cached offline runs for the tests (each configuration simulated once per session)."""

from __future__ import annotations

from functools import cache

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
