"""The offline simulator against physics and the paper: energy, tracking, strategies, Table 5."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.sim.offline import energy_terms_kwh
from tests.sims import CYCLES, DUAL_STRATEGIES, base_config, run
from vcu_sim.interface import Mode
from vcu_sim.strategies import Swarm, feasible_range, make_strategy

ALL = (*DUAL_STRATEGIES, "single")


@pytest.mark.parametrize("cycle", CYCLES)
@pytest.mark.parametrize("strategy", ALL)
def test_energy_closes(cycle: str, strategy: str) -> None:
    r = run(cycle, strategy)
    e = energy_terms_kwh(r.trace, 0.1)
    sinks = (e["road_load"] + e["drivetrain_loss"] + e["motor_loss"] + e["friction_brake"]
             + e["battery_joule"] + e["kinetic"])  # fmt: skip
    assert e["battery"] == pytest.approx(sinks, rel=0.005)
    # Every loss term is a loss.
    for k in ("drivetrain_loss", "motor_loss", "friction_brake", "battery_joule"):
        assert e[k] >= 0.0
    # SOC by coulomb counting agrees with the integrated current.
    tr = r.trace
    dsoc = tr["battery_current_a"].sum() * 0.1 / 3600 / 375
    assert 0.9 - tr["soc"].iloc[-1] == pytest.approx(dsoc, rel=1e-9)


@pytest.mark.parametrize("cycle", CYCLES)
def test_driver_tracks_within_0_4_kmh(cycle: str) -> None:
    s = run(cycle, "anlpso").summary
    assert s["tracking_error_max_unlimited_kmh"] <= 0.4
    assert s["distance_km"] == pytest.approx({"nedc": 10.548, "wltc": 21.327}[cycle], rel=0.002)


@pytest.mark.parametrize("cycle", CYCLES)
@pytest.mark.parametrize("strategy", ALL)
def test_limits_hold(cycle: str, strategy: str) -> None:
    tr = run(cycle, strategy).trace
    cfg = base_config(cycle)
    env = cfg.plant.motor.envelope
    scale = 2.0 if strategy == "single" else 1.0
    for m in ("em1", "em2"):
        t = tr[f"{m}_torque_nm"].to_numpy()
        n = tr[f"{m}_speed_rpm"].to_numpy()
        assert np.all(n <= 7500 + 1e-6)
        lim = np.interp(n, env.speed_rpm, env.max_drive_nm) * scale
        assert np.all(t <= lim * 1.02 + 1e-9)  # limits sampled at step start, speed moves a little
    drive = tr["mode"].to_numpy() == int(Mode.ELECTRIC)
    # eq. 14: no motor drives the other, alpha within [0, 0.5].
    assert np.all(tr["em1_torque_nm"].to_numpy()[drive] >= 0)
    assert np.all(tr["em2_torque_nm"].to_numpy()[drive] >= 0)
    assert np.all((tr["alpha"] >= 0) & (tr["alpha"] <= 0.5))
    assert np.all(tr["soc"].between(0.0, 1.0))


#: Cycle motor loss gap of the paper's ANLPSO to the exhaustive optimum over seeds 0-2, measured:
#: NEDC 0.214-0.253 %, WLTC 0.142-0.168 % (it sometimes settles on the worse of two modes).
ANLPSO_GAP = {"nedc": (0.0020, 0.0026), "wltc": (0.0013, 0.0018)}


@pytest.mark.parametrize("cycle", CYCLES)
def test_paper_anlpso_within_its_measured_gap_of_optimal(cycle: str) -> None:
    opt = run(cycle, "optimal").summary["motor_loss_kwh"]
    lo, hi = ANLPSO_GAP[cycle]
    for seed in range(3):
        a = run(cycle, "anlpso", seed).summary["motor_loss_kwh"]
        assert lo <= a / opt - 1 <= hi


@pytest.mark.parametrize("cycle", CYCLES)
def test_anlpso_bounds_within_0_003_pct_of_optimal(cycle: str) -> None:
    # measured over seeds 0-2: NEDC 0.0003-0.0005 %, WLTC 0.0020-0.0023 %
    opt = run(cycle, "optimal").summary["motor_loss_kwh"]
    for seed in range(3):
        a = run(cycle, "anlpso_bounds", seed).summary["motor_loss_kwh"]
        assert opt <= a * (1 + 1e-9)
        assert a <= opt * (1 + 3e-5)
        assert a < run(cycle, "anlpso", seed).summary["motor_loss_kwh"]


@pytest.mark.parametrize("cycle", CYCLES)
def test_table_within_0_05_pct_of_optimal(cycle: str) -> None:
    opt = run(cycle, "optimal").summary["motor_loss_kwh"]
    assert run(cycle, "table").summary["motor_loss_kwh"] <= opt * 1.0005


@pytest.mark.parametrize("cycle", CYCLES)
def test_anlpso_beats_pso_over_seeds(cycle: str) -> None:
    opt = run(cycle, "optimal").summary["motor_loss_kwh"]
    pso = [run(cycle, "pso", s).summary["motor_loss_kwh"] / opt - 1 for s in range(3)]
    for name in ("anlpso", "anlpso_bounds"):
        anl = [run(cycle, name, s).summary["motor_loss_kwh"] / opt - 1 for s in range(3)]
        assert max(anl) < min(pso)
    assert np.mean(pso) > 0.003  # standard PSO misses the optimum measurably


@pytest.mark.parametrize("cycle", CYCLES)
def test_table5_ordering(cycle: str) -> None:
    c = {
        s: run(cycle, s).summary["consumption_kwh_per_100km"]
        for s in ("single", "even", "rule", "anlpso", "anlpso_bounds", "optimal")
    }
    assert c["single"] > c["even"] > c["anlpso"]
    assert c["rule"] > c["anlpso"] > c["anlpso_bounds"] >= c["optimal"] - 1e-9
    # Within ~7 % of the paper's kWh/100 km (not tuned; REPORT.md explains the distance).
    paper = {"nedc": (20.29, 18.15, 18.05, 17.88), "wltc": (23.16, 20.65, 20.54, 20.34)}[cycle]
    for name, ref in zip(("single", "even", "rule", "anlpso"), paper, strict=True):
        assert c[name] == pytest.approx(ref, rel=0.07)


def test_validation_case_soc() -> None:
    # Paper: NEDC, even split, no regeneration, SOC 90 % -> 84.87 % simulated, 84.8 % measured.
    s = run("nedc", "even", regen=False).summary
    assert s["regen_energy_kwh"] == 0.0
    assert s["soc_end"] == pytest.approx(0.8487, abs=0.003)


def test_seeded_runs_repeat_exactly() -> None:
    cfg = base_config("nedc")
    emap, env = cfg.plant.motor.efficiency_map, cfg.plant.motor.envelope
    a = make_strategy(cfg.strategy, emap, env)
    b = make_strategy(cfg.strategy, emap, env)
    xs = [(80.0, 3000.0), (30.0, 5400.0), (150.0, 1500.0)] * 5
    assert [a.alpha(t, n, n, 117, 117) for t, n in xs] == [
        b.alpha(t, n, n, 117, 117) for t, n in xs
    ]


STRATS = {name: make_strategy(base_config("nedc").strategy.__class__(name=name),
                              base_config("nedc").plant.motor.efficiency_map,
                              base_config("nedc").plant.motor.envelope)
          for name in DUAL_STRATEGIES}  # fmt: skip


@settings(max_examples=150, deadline=None)
@given(st.floats(0.1, 234.0), st.floats(0.0, 7500.0), st.floats(0.0, 117.0), st.floats(0.0, 117.0))
def test_every_strategy_honours_eq14(td: float, n: float, t1max: float, t2max: float) -> None:
    td = min(td, t1max + t2max)
    if td <= 0.0:
        return
    for s in STRATS.values():
        a = s.alpha(td, n, n, t1max, t2max)
        assert 0.0 <= a <= 1.0
        assert a * td <= t2max * (1 + 1e-9) + 1e-9
        assert (1 - a) * td <= t1max * (1 + 1e-9) + 1e-9
        if td <= 2 * t1max and td * 0.5 <= t1max:
            assert a <= 0.5  # the symmetric range of the paper whenever EM1 can take half


@settings(max_examples=60, deadline=None)
@given(st.floats(1.0, 234.0), st.floats(100.0, 7500.0))
def test_optimal_is_an_upper_bound(td: float, n: float) -> None:
    cfg = base_config("nedc")
    tmax = cfg.plant.motor.envelope.drive_limit_nm(n)
    td = min(td, 2 * tmax)
    lo, hi = feasible_range(td, tmax, tmax)
    f_opt = STRATS["optimal"].fitness(td, n, n, STRATS["optimal"].choose(td, n, n, lo, hi))
    for name in ("even", "rule", "anlpso", "anlpso_bounds", "table"):
        a = STRATS[name].choose(td, n, n, lo, hi)
        assert STRATS[name].fitness(td, n, n, a) <= f_opt + 1e-3  # optimal grid 0.001


def test_figure17_case_converges() -> None:
    # Paper Fig. 17: T_r = 85 Nm at 5400 rpm; ANLPSO finds the best fitness by iteration ~9.
    cfg = base_config("nedc")
    s = Swarm(cfg.plant.motor.efficiency_map, cfg.strategy, adaptive=True)
    tmax = cfg.plant.motor.envelope.drive_limit_nm(5400)
    lo, hi = feasible_range(85.0, tmax, tmax)
    a, f, hist_g, hist_f = s.run(85.0, 5400.0, 5400.0, lo, hi, history=True)
    assert len(hist_f) == 20 and np.all(np.diff(hist_f) >= 0)
    assert hist_f[-1] == pytest.approx(f)
    best = STRATS["optimal"].fitness(
        85.0, 5400, 5400, STRATS["optimal"].choose(85.0, 5400, 5400, lo, hi)
    )
    assert f >= best * (1 - 1e-4)
