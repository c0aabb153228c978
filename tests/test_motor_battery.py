"""Motor map, torque envelope and battery: the numbers the models are built from."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.errors import HilError
from hil.sim.config import load_config
from hil.sim.data_io import load_efficiency_map
from plant.battery import Battery
from vcu_sim.strategies import Optimal, feasible_range

CFG = load_config()
MOTOR = CFG.plant.motor


def test_etg029_envelope() -> None:
    env = MOTOR.envelope
    omega = env.speed_rpm * np.pi / 30
    assert env.max_drive_nm.max() == pytest.approx(117.0)
    assert (env.max_drive_nm * omega).max() == pytest.approx(44600.0, rel=1e-9)
    assert env.speed_rpm[-1] == 7500.0
    assert MOTOR.efficiency_map.speed_rpm[-1] == pytest.approx(7500.0)
    # Peak efficiency of the measured map: 96.39 % at 4500 rpm, 117.6 Nm, scaled.
    e = MOTOR.efficiency_map
    i, j = np.unravel_index(np.argmax(e.efficiency), e.efficiency.shape)
    assert e.efficiency[i, j] == pytest.approx(0.9639)
    assert e.speed_rpm[i] == pytest.approx(4500 * 7500 / 8500)
    assert e.torque_nm[j] == pytest.approx(117.6 * 117 / 274.4)


def test_bilinear_hits_nodes_and_interpolates() -> None:
    e = MOTOR.efficiency_map
    for i in (0, 5, 17):
        for j in (0, 9, 19):
            assert e.eta(e.speed_rpm[i], e.torque_nm[j]) == pytest.approx(e.efficiency[i, j])
    n = 0.5 * (e.speed_rpm[8] + e.speed_rpm[9])
    t = 0.5 * (e.torque_nm[12] + e.torque_nm[13])
    assert e.eta(n, t) == pytest.approx(e.efficiency[8:10, 12:14].mean())


@settings(max_examples=200, deadline=None)
@given(st.floats(0, 7500), st.floats(-70, 117))
def test_power_loss_nonnegative(n: float, t: float) -> None:
    p = MOTOR.efficiency_map.power_w(n, t)
    mech = t * n * np.pi / 30
    assert p - mech >= -1e-9  # a motor never creates energy
    if t < 0:
        assert p <= 0.0  # generating: power flows into the battery


def test_interior_optima_exist() -> None:
    # On this measured map the best split is often neither single motor nor even split.
    op = Optimal(MOTOR.efficiency_map, CFG.strategy)
    interior = total = 0
    for n in np.linspace(200, 7500, 30):
        tmax = MOTOR.envelope.drive_limit_nm(n)
        for td in np.linspace(1, 2 * tmax, 30):
            lo, hi = feasible_range(td, tmax, tmax)
            a = op.choose(td, n, n, lo, hi)
            total += 1
            interior += 0.005 < a < 0.495 and a > lo + 1e-6
    assert 0.2 < interior / total < 0.5


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("speed_rpm,0,10\n0,90,nan\n100,90,90\n", "not a finite number"),
        ("speed_rpm,0,10\n100,90,90\n0,90,90\n", "speed_rpm axis must increase"),
        ("speed_rpm,10,0\n0,90,90\n100,90,90\n", "torque header axis must increase"),
        ("speed_rpm,0,10\n0,90,120\n100,90,90\n", r"efficiency must be in \(0, 1\]"),
        ("speed_rpm,0,10\n0,0,50\n100,90,90\n", r"efficiency must be in \(0, 1\]"),
        ("rpm,0,10\n0,90,90\n100,90,90\n", "expected a first column 'speed_rpm'"),
        ("speed_rpm,a,b\n0,90,90\n100,90,90\n", "must be numbers"),
    ],
)
def test_bad_maps(tmp_path, text: str, needle: str) -> None:
    p = tmp_path / "map.csv"
    p.write_text(text)
    with pytest.raises(HilError, match=needle):
        load_efficiency_map(str(p))


def test_missing_map() -> None:
    with pytest.raises(HilError, match="not found"):
        load_efficiency_map("/nonexistent/map.csv")


BAT = Battery(CFG.plant.battery)


def test_ocv_table() -> None:
    assert BAT.ocv_v(0.5) == pytest.approx(36 * 3.28)
    assert BAT.ocv_v(1.0) == pytest.approx(36 * 3.45)
    assert 0.015 <= BAT.resistance_ohm(0.5) <= 0.020


@settings(max_examples=200, deadline=None)
@given(st.floats(0.05, 1.0), st.floats(-60e3, 150e3))
def test_battery_step_is_exact(soc: float, p_w: float) -> None:
    s = BAT.step(soc, p_w, 0.1)
    assert s.voltage_v * s.current_a == pytest.approx(p_w, rel=1e-9, abs=1e-6)
    assert s.chemical_power_w == pytest.approx(p_w + s.joule_loss_w, rel=1e-9, abs=1e-6)
    assert soc - s.soc == pytest.approx(s.current_a * 0.1 / 3600 / 375, rel=1e-12, abs=1e-15)
