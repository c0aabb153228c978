"""The plant and the VCU link against each other through nothing but names: the plant's report
carries the VCU's input names (DBC signals), the plant takes any object with the command fields,
and the VCU's calibration is built from the same TOML values as the plant."""

from __future__ import annotations

from dataclasses import dataclass, fields

import pytest

from hil.can.codec import load_dbc
from hil.sim.config import load_config
from hil.sim.offline import build_plant, vcu_inputs
from plant.model import NodeReport
from vcu_sim.interface import Mode, VcuInputs, VcuOutputs


def test_report_fields_are_the_vcu_inputs_and_dbc_signals() -> None:
    report = [f.name for f in fields(NodeReport)]
    inputs = [f.name for f in fields(VcuInputs)]
    assert inputs == [*report, "inputs_valid"]  # same names, same order (vcu_inputs relies on it)
    signals = {s.name for m in load_dbc().messages for s in m.signals}
    assert set(report) <= signals


def test_vcu_inputs_map_every_field_by_name() -> None:
    names = [f.name for f in fields(NodeReport)]
    report = NodeReport(*(float(i) + 0.5 for i in range(len(names))))
    inp = vcu_inputs(report)
    assert [getattr(inp, n) for n in names] == [i + 0.5 for i in range(len(names))]
    assert inp.inputs_valid is True


@dataclass
class _ForeignCommand:
    """A command that is no VcuOutputs: only the four fields the plant reads."""

    em1_torque_cmd_nm: float
    em2_torque_cmd_nm: float
    hyd_brake_front_nm: float
    hyd_brake_rear_nm: float


def test_plant_takes_any_object_with_the_command_fields() -> None:
    cfg = load_config()
    plant = build_plant(cfg)
    s = plant.initial_state(0.9)
    s.speed_mps = 10.0
    sensed = plant.sense(s)
    ours = VcuOutputs(int(Mode.ELECTRIC), 40.0, 25.0, 30.0, 20.0, 0.4, 65.0, 0.0)
    _, a = plant.step(s, sensed, ours)
    _, b = plant.step(s, sensed, _ForeignCommand(40.0, 25.0, 30.0, 20.0))
    assert a == b
    assert (a.em1_torque_nm, a.em2_torque_nm) == (40.0, 25.0)
    assert (a.hyd_brake_front_nm, a.hyd_brake_rear_nm) == (30.0, 20.0)


@pytest.mark.parametrize(
    "overrides",
    [{}, {"vehicle.wheel_radius_m": 0.3, "brakes.front_share": 0.6, "vehicle.mass_kg": 1500.0}],
)
def test_vcu_calibration_is_the_tomls_values(overrides: dict[str, float]) -> None:
    cfg = load_config(overrides=overrides)
    cal = cfg.vcu.calibration
    assert cal.wheel_radius_m == overrides.get("vehicle.wheel_radius_m", 0.273)
    assert cal.wheel_radius_m == cfg.plant.vehicle.wheel_radius_m
    assert (cal.final_drive_ratio, cal.transmission_efficiency) == (6.732, 0.9504)
    assert cal.effective_mass_kg == pytest.approx(overrides.get("vehicle.mass_kg", 2000.0) * 1.12)
    assert cal.brake_front_share == overrides.get("brakes.front_share", 0.65)
    assert (cal.max_brake_torque_nm, cal.regen_min_speed_kmh) == (6000.0, 5.0)
    assert cal.hydraulic_only_decel_mps2 == 3.0
    assert cal.envelope.max_speed_rpm == cfg.vcu.motor_max_speed_rpm == 7500.0
    assert cal.efficiency_map is cfg.plant.motor.efficiency_map  # one map, built once
