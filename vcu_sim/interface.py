"""What the VCU reads and what it commands: the contract between plant, VCU and the harness.

Field names carry units and are, one for one, the names of the DBC signals that carry them
(``dbc/dual_ev.dbc``), so the harness maps frames to these dataclasses by name and nothing is
typed twice. The VCU never sees a frame: the harness decodes, checks and fills ``inputs_valid``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

#: Names of the torque split strategies of the lower layer (``vcu_sim.strategies``): ``anlpso`` is
#: the paper's algorithm, ``anlpso_bounds`` ours (the same swarm plus the range ends as candidates).
STRATEGIES = ("even", "rule", "pso", "anlpso", "anlpso_bounds", "optimal", "table")


class Mode(IntEnum):
    """Operating mode chosen by the decision layer (paper Figure 6), plus the safe state."""

    STANDSTILL = 0
    ELECTRIC = 1
    REGEN_BRAKE = 2
    HYDRAULIC_BRAKE = 3
    COAST = 4
    SAFE_STATE = 15


@dataclass(slots=True)
class VcuInputs:
    """Everything the VCU acquires in one task period (pedals, motors, battery, vehicle)."""

    accel_pedal: float  # 0..1, driver robot acceleration pedal
    brake_cmd: float  # 0..1, driver robot brake command
    vehicle_speed_kmh: float
    em1_speed_rpm: float  # rear motor
    em2_speed_rpm: float  # front motor
    em1_max_drive_torque_nm: float  # available at present speed, >= 0
    em2_max_drive_torque_nm: float
    em1_max_regen_torque_nm: float  # magnitude, >= 0
    em2_max_regen_torque_nm: float
    soc: float  # 0..1
    pack_voltage_v: float
    pack_current_a: float  # > 0 discharging
    max_discharge_current_a: float
    max_charge_current_a: float
    inputs_valid: bool = True  # False: stale/corrupt data, the VCU goes to its safe state


@dataclass(slots=True)
class VcuOutputs:
    """The VCU's commands and its reported state for one task period."""

    mode: int  # a Mode value
    em1_torque_cmd_nm: float  # signed, < 0 regenerating
    em2_torque_cmd_nm: float
    hyd_brake_front_nm: float  # friction brake torque request at the front wheels, >= 0
    hyd_brake_rear_nm: float
    alpha: float  # torque split ratio T_EM2 / T_d in drive (0 when not driving)
    drive_torque_demand_nm: float  # T_d, sum over motors, motor side
    brake_torque_demand_nm: float  # total braking torque demanded at the wheels

    @staticmethod
    def safe_state() -> VcuOutputs:
        """Zero torque, no hydraulic request: the plant's brake controller takes over."""
        return VcuOutputs(int(Mode.SAFE_STATE), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
