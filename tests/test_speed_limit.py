"""The motors' maximum speed: no torque at or above it (envelope, plant, VCU), the uncapped cycles
become speed-limited and say so, and the capped Table 5 runs do not move."""

from __future__ import annotations

from dataclasses import replace
from functools import cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calib.maps import TorqueEnvelope
from hil.sim.config import load_config
from hil.sim.offline import SimResult, build_plant, build_vcu, simulate
from plant.model import PlantState
from plant.vehicle import KMH_PER_MPS
from tests.sims import run
from vcu_sim.interface import STRATEGIES, Mode, VcuInputs, VcuOutputs

N_MAX = 7500.0  # motor.max_speed_rpm of the default vehicle
UNCAPPED = ("nedc", "wltc3a", "wltc3b")
ENV = load_config().plant.motor.envelope
VCU = build_vcu(load_config())  # ANLPSO


@cache
def uncapped(cycle: str) -> SimResult:
    """The default vehicle (ANLPSO) on a cycle without the 85 km/h cap."""
    return simulate(load_config(overrides={"cycle.name": cycle, "cycle.speed_cap_kmh": "none"}))


def test_envelope_ends_at_max_speed() -> None:
    env = ENV
    assert env.max_speed_rpm == N_MAX
    assert env.taper_from_rpm == pytest.approx(7350.0)  # 2 % of the maximum speed
    data_drive = np.interp(7350.0, env.speed_rpm, env.max_drive_nm)
    assert data_drive == pytest.approx(44600.0 / (7350.0 * np.pi / 30))
    assert env.drive_limit_nm(7350.0) == pytest.approx(data_drive)
    mid_drive = np.interp(7425.0, env.speed_rpm, env.max_drive_nm) / 2  # half way down the taper
    assert env.drive_limit_nm(7425.0) == pytest.approx(mid_drive)
    assert env.drive_limit_nm(-7425.0) == pytest.approx(mid_drive)
    mid_regen = np.interp(7425.0, env.speed_rpm, env.max_regen_nm) / 2
    assert env.regen_limit_nm(7425.0) == pytest.approx(mid_regen)
    for n in (7500.0, 7500.001, 8590.0, 20000.0, -7500.0):
        assert env.drive_limit_nm(n) == 0.0
        assert env.regen_limit_nm(n) == 0.0
    assert np.array_equal(env.drive_limits_nm(np.array([0.0, 7500.0])), [117.0, 0.0])


def test_envelope_data_ending_early_taper_from_their_end() -> None:
    env = TorqueEnvelope(np.array([0.0, 6000.0]), np.array([100.0, 60.0]),
                         np.array([80.0, 40.0]), max_speed_rpm=7500.0)  # fmt: skip
    assert env.taper_from_rpm == 6000.0
    assert env.drive_limit_nm(6000.0) == pytest.approx(60.0)
    assert env.drive_limit_nm(6750.0) == pytest.approx(30.0)
    assert env.regen_limit_nm(7000.0) == pytest.approx(40.0 / 3.0)
    assert env.drive_limit_nm(7500.0) == 0.0
    # Without a maximum speed the last data point is it (a hard cut there, taper 0).
    hard = TorqueEnvelope(np.array([0.0, 6000.0]), np.array([100.0, 60.0]),
                          np.array([80.0, 40.0]))  # fmt: skip
    assert hard.max_speed_rpm == 6000.0
    assert hard.drive_limit_nm(5999.0) == pytest.approx(60.0 + 40.0 / 6000.0)
    assert hard.drive_limit_nm(6000.0) == 0.0
    with pytest.raises(ValueError, match="taper_rpm"):
        TorqueEnvelope(np.array([0.0, 6000.0]), np.ones(2), np.ones(2), taper_rpm=6000.0)


@settings(max_examples=200, deadline=None)
@given(st.floats(N_MAX, 1e5))
def test_no_torque_at_or_above_max_speed(n: float) -> None:
    motor = load_config().plant.motor
    assert motor.envelope.drive_limit_nm(n) == 0.0
    assert motor.envelope.regen_limit_nm(n) == 0.0
    assert motor.doubled().envelope.drive_limit_nm(n) == 0.0  # the single powertrain's motor


def _state_at_rpm(cfg, n_rpm: float) -> PlantState:
    plant = build_plant(cfg)
    s = plant.initial_state(0.9)
    s.speed_mps = n_rpm / cfg.plant.vehicle.motor_speed_rpm(1.0)
    return s


@pytest.mark.parametrize("powertrain", ["dual", "single"])
def test_plant_reports_and_delivers_no_torque_at_max_speed(powertrain: str) -> None:
    cfg = load_config(overrides={"powertrain.type": powertrain, "cycle.speed_cap_kmh": "none"})
    plant = build_plant(cfg)
    for n in (N_MAX + 1e-6, 8000.0):  # (7500 rpm itself rounds either way through m/s)
        s = _state_at_rpm(cfg, n)
        inp = plant.sense(s).report
        assert inp.em1_speed_rpm == pytest.approx(n)
        assert (inp.em1_max_drive_torque_nm, inp.em1_max_regen_torque_nm) == (0.0, 0.0)
        assert (inp.em2_max_drive_torque_nm, inp.em2_max_regen_torque_nm) == (0.0, 0.0)
        # A command the MCUs would not accept: they deliver nothing.
        sensed = plant.sense(s)
        for t in (200.0, -200.0):
            _, rec = plant.step(s, sensed, VcuOutputs(int(Mode.ELECTRIC), t, t, 0, 0, 0.5, 0, 0))
            assert (rec.em1_torque_nm, rec.em2_torque_nm, rec.em1_power_w) == (0.0, 0.0, 0.0)
    # Just below the maximum speed the reported limits allow some torque, but a step whose mean
    # speed reaches the maximum delivers none (the MCUs' speed limiter).
    s = _state_at_rpm(cfg, N_MAX - 0.05)
    sensed = plant.sense(s)
    assert sensed.report.em1_max_drive_torque_nm > 0.0
    big = VcuOutputs(int(Mode.ELECTRIC), 1e4, 1e4, 0.0, 0.0, 0.5, 0.0, 0.0)
    sensed.report.em1_max_drive_torque_nm = sensed.report.em2_max_drive_torque_nm = 1e4
    _, rec = plant.step(s, sensed, big)
    assert rec.em1_speed_rpm < N_MAX
    assert (rec.em1_torque_nm, rec.em2_torque_nm) == (0.0, 0.0)


def _inputs(n_rpm: float, pedal: float, brake: float, limit_nm: float) -> VcuInputs:
    v_kmh = n_rpm / load_config().plant.vehicle.motor_speed_rpm(1.0) * KMH_PER_MPS
    return VcuInputs(pedal, brake, v_kmh, n_rpm, n_rpm, limit_nm, limit_nm, limit_nm, limit_nm,
                     0.6, 118.0, 0.0, 750.0, 375.0)  # fmt: skip


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_vcu_commands_no_torque_at_max_speed_whatever_the_mcus_report(strategy: str) -> None:
    cfg = replace(load_config(), strategy=replace(load_config().strategy, name=strategy))
    vcu = build_vcu(cfg)
    assert vcu.p.motor_max_speed_rpm == N_MAX
    for n in (N_MAX, 9000.0):
        out = vcu.step(_inputs(n, 1.0, 0.0, 50.0))  # the MCUs wrongly report 50 Nm
        assert (out.em1_torque_cmd_nm, out.em2_torque_cmd_nm) == (0.0, 0.0)
        assert out.drive_torque_demand_nm == 0.0
        out = vcu.step(_inputs(n, 0.0, 0.3, 50.0))  # braking: all hydraulic
        assert out.mode == int(Mode.REGEN_BRAKE)
        assert (out.em1_torque_cmd_nm, out.em2_torque_cmd_nm) == (0.0, 0.0)
        assert out.hyd_brake_front_nm + out.hyd_brake_rear_nm == pytest.approx(0.3 * 6000.0)
    below = vcu.step(_inputs(N_MAX - 1.0, 1.0, 0.0, 50.0))
    assert below.em1_torque_cmd_nm + below.em2_torque_cmd_nm == pytest.approx(100.0)


@settings(max_examples=100, deadline=None)
@given(st.floats(N_MAX, 2e4), st.floats(0.0, 1.0), st.floats(0.0, 1.0), st.floats(0.0, 300.0))
def test_vcu_never_commands_torque_above_max_speed(n, pedal, brake, limit) -> None:
    out = VCU.step(_inputs(n, pedal, brake, limit))
    assert (out.em1_torque_cmd_nm, out.em2_torque_cmd_nm) == (0.0, 0.0)


@pytest.mark.parametrize("cycle", UNCAPPED)
def test_uncapped_cycles_stay_below_max_speed(cycle: str) -> None:
    tr = uncapped(cycle).trace
    for m in ("em1", "em2"):
        n = tr[f"{m}_speed_rpm"].to_numpy()
        t = tr[f"{m}_torque_nm"].to_numpy()
        assert n.max() < N_MAX
        assert np.all(t[n >= N_MAX] == 0.0)
        # Top speed where the taper's torque meets the road load: 7421 rpm, 113.45 km/h.
        assert n.max() == pytest.approx(7421.2, abs=0.5)
        # Within the taper: the limit (sampled at the step's start, 0.4 Nm/rpm steep) holds.
        top = n > 7000.0
        assert np.all(np.abs(t[top]) <= ENV.drive_limits_nm(n[top]) + 2.5)
    assert tr["speed_kmh"].max() == pytest.approx(113.45, abs=0.05)


def test_wltc3b_uncapped_is_speed_limited_and_says_so() -> None:
    s = uncapped("wltc3b").summary
    assert s["speed_limited_s"] == pytest.approx(121.5, abs=1.0)
    assert s["torque_limited_s"] >= s["speed_limited_s"]  # the driver saturates there too
    # The trace asks for 131.3 km/h, the vehicle does 113.45 km/h.
    assert s["tracking_error_max_kmh"] == pytest.approx(131.3 - 113.45, abs=0.1)
    assert s["tracking_error_rms_kmh"] > 2.5
    nedc = uncapped("nedc").summary  # 120 km/h for 10 s
    assert nedc["speed_limited_s"] == pytest.approx(19.7, abs=1.0)
    assert nedc["tracking_error_max_kmh"] == pytest.approx(120.0 - 113.45, abs=0.5)


@pytest.mark.parametrize("cycle", ["nedc", "wltc"])
def test_capped_runs_are_not_speed_limited(cycle: str) -> None:
    s = run(cycle, "anlpso").summary
    assert s["speed_limited_s"] == 0.0
    assert s["tracking_error_max_kmh"] < 1e-9


#: README Table 5, kWh/100 km (anlpso: the paper's ANLPSO, anlpso_bounds: ours).
TABLE5 = {
    "nedc": {"single": 21.50, "even": 19.24, "rule": 18.92, "anlpso": 18.81,
             "anlpso_bounds": 18.80},
    "wltc": {"single": 24.72, "even": 22.01, "rule": 21.58, "anlpso": 21.54,
             "anlpso_bounds": 21.54},
}  # fmt: skip


@pytest.mark.parametrize("cycle", ["nedc", "wltc"])
def test_capped_table5_does_not_move(cycle: str) -> None:
    for strategy, kwh in TABLE5[cycle].items():
        c = run(cycle, strategy).summary["consumption_kwh_per_100km"]
        assert round(c, 2) == kwh, strategy
