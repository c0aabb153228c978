"""The VCU's three layers (paper section 3): demanded torque, mode decision, torque split.

``Vcu.step(VcuInputs) -> VcuOutputs`` is the whole task of one period. The object keeps only
the mode machine's memory (the SOC_h hysteresis) and the strategy's seeded generator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

from calib.maps import EfficiencyMap, TorqueEnvelope
from vcu_sim.interface import Mode, VcuInputs, VcuOutputs
from vcu_sim.strategies import SplitStrategy


@dataclass(frozen=True)
class VcuCalibration:
    """What the VCU knows of the vehicle it runs on, held as its own data (it links against no
    plant): the gearing and wheels it converts torques with, its brake calibration, and the
    motor map and envelope its torque split optimises over (the same motor on both axles)."""

    wheel_radius_m: float
    final_drive_ratio: float  # motor turns per wheel turn, both axles
    transmission_efficiency: float  # reducer, either direction of power flow
    effective_mass_kg: float  # mass with rotating inertia: deceleration from a braking torque
    brake_front_share: float  # beta: the front axle's share of the braking torque
    max_brake_torque_nm: float  # G_brk: wheel braking torque at full brake command
    regen_min_speed_kmh: float  # below this, hydraulic only
    hydraulic_only_decel_mps2: float  # above this demanded deceleration, hydraulic only
    efficiency_map: EfficiencyMap
    envelope: TorqueEnvelope  # one motor's; its max_speed_rpm holds for both motors
    regen_transmission: str = "loss"  # "eq3": eta_t multiplies in regen too (the plant's switch)


@dataclass(frozen=True)
class VcuParams:
    """Settings of the VCU: its calibration of the vehicle and the limits of the mode logic."""

    calibration: VcuCalibration
    soc_low: float = 0.1  # SOC_l: no electric drive at or below
    soc_high: float = 0.95  # SOC_h: no regeneration at or above
    soc_hysteresis: float = 0.01
    regen_enabled: bool = True
    powertrain: Literal["dual", "single"] = "dual"
    single_axle: Literal["rear", "front"] = "rear"
    standstill_kmh: float = 0.1

    @property
    def motor_max_speed_rpm(self) -> float:
        """Both motors: no drive or regen torque at or above this speed (rpm)."""
        return self.calibration.envelope.max_speed_rpm


class Vcu:
    """The VCU application: one instance per run."""

    def __init__(self, params: VcuParams, strategy: SplitStrategy) -> None:
        self.p = params
        self.strategy = strategy
        self._regen_inhibit = False
        c = params.calibration
        # regen: wheel torque per motor torque (/ eta_t: a loss; x eta_t: eq. 3 literally)
        if c.regen_transmission == "eq3":
            self._wheel_per_motor = c.final_drive_ratio * c.transmission_efficiency
        else:
            self._wheel_per_motor = c.final_drive_ratio / c.transmission_efficiency
        self._rad_s_per_rpm = math.pi / 30.0
        self._n_max_rpm = params.motor_max_speed_rpm

    # -- inputs -------------------------------------------------------------------------------
    def speed_limited(self, inp: VcuInputs) -> VcuInputs:
        """The inputs with zero drive and regen torque available on a motor at or above its
        maximum speed, whatever its MCU reports: the VCU keeps the limit itself, so nothing it
        demands, optimises over or commands needs torque there."""
        n_max = self._n_max_rpm
        over1 = abs(inp.em1_speed_rpm) >= n_max
        over2 = abs(inp.em2_speed_rpm) >= n_max
        if not (over1 or over2):
            return inp
        out = replace(inp)
        if over1:
            out.em1_max_drive_torque_nm = out.em1_max_regen_torque_nm = 0.0
        if over2:
            out.em2_max_drive_torque_nm = out.em2_max_regen_torque_nm = 0.0
        return out

    # -- upper layer --------------------------------------------------------------------------
    def drive_demand_nm(self, inp: VcuInputs) -> float:
        """T_d = pedal x sum of available drive torques, within the BMS discharge power."""
        t_avail = inp.em1_max_drive_torque_nm + inp.em2_max_drive_torque_nm
        td = max(0.0, min(1.0, inp.accel_pedal)) * t_avail
        omega = max(inp.em1_speed_rpm, inp.em2_speed_rpm) * self._rad_s_per_rpm
        p_max = inp.pack_voltage_v * inp.max_discharge_current_a
        if omega > 1.0 and td * omega > p_max:
            td = p_max / omega
        return td

    def brake_demand_nm(self, inp: VcuInputs) -> float:
        """Wheel braking torque demanded: brake command x G_brk."""
        return max(0.0, min(1.0, inp.brake_cmd)) * self.p.calibration.max_brake_torque_nm

    # -- decision layer -----------------------------------------------------------------------
    def decide(self, inp: VcuInputs, td: float, tb: float) -> Mode:
        """Figure 6: electric drive, regenerative or hydraulic braking, coast or standstill."""
        p = self.p
        if inp.soc >= p.soc_high:
            self._regen_inhibit = True
        elif inp.soc < p.soc_high - p.soc_hysteresis:
            self._regen_inhibit = False
        if tb > 0.0:
            c = p.calibration
            decel = tb / c.wheel_radius_m / c.effective_mass_kg
            if (
                p.regen_enabled
                and not self._regen_inhibit
                and inp.vehicle_speed_kmh > c.regen_min_speed_kmh
                and decel <= c.hydraulic_only_decel_mps2
            ):
                return Mode.REGEN_BRAKE
            return Mode.HYDRAULIC_BRAKE
        if td > 0.0 and inp.soc > p.soc_low:
            return Mode.ELECTRIC
        if inp.vehicle_speed_kmh < p.standstill_kmh:
            return Mode.STANDSTILL
        return Mode.COAST

    # -- lower layer --------------------------------------------------------------------------
    def step(self, inp: VcuInputs) -> VcuOutputs:
        """One VCU task: read inputs, decide the mode, split the torque."""
        self.strategy.begin_step()
        if not inp.inputs_valid:
            return VcuOutputs.safe_state()
        inp = self.speed_limited(inp)
        td = self.drive_demand_nm(inp)
        tb = self.brake_demand_nm(inp)
        mode = self.decide(inp, td, tb)
        if mode == Mode.ELECTRIC:
            if self.p.powertrain == "single":
                t1, t2, alpha = min(td, inp.em1_max_drive_torque_nm), 0.0, 0.0
            else:
                alpha = self.strategy.alpha(
                    td,
                    inp.em1_speed_rpm,
                    inp.em2_speed_rpm,
                    inp.em1_max_drive_torque_nm,
                    inp.em2_max_drive_torque_nm,
                )
                t2 = alpha * td
                t1 = td - t2
            return VcuOutputs(int(mode), t1, t2, 0.0, 0.0, alpha, td, 0.0)
        if mode == Mode.REGEN_BRAKE:
            t1, t2, hf, hr = self.regen_split(inp, tb)
            return VcuOutputs(int(mode), t1, t2, hf, hr, 0.0, 0.0, tb)
        if mode == Mode.HYDRAULIC_BRAKE:
            front = self.p.calibration.brake_front_share * tb
            return VcuOutputs(int(mode), 0.0, 0.0, front, tb - front, 0.0, 0.0, tb)
        return VcuOutputs(int(mode), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def regen_split(self, inp: VcuInputs, tb: float) -> tuple[float, float, float, float]:
        """Energy-recovery-priority braking: each axle's share (fixed front share) is
        regenerated by the motor on that axle within its regen limit and the BMS charge power;
        the rest of each axle's share is hydraulic. Returns (T_EM1, T_EM2, hyd front, hyd rear).
        """
        p = self.p
        front = p.calibration.brake_front_share * tb
        rear = tb - front
        g = self._wheel_per_motor  # wheel torque per motor torque when regenerating
        if p.powertrain == "single":
            axle = front if p.single_axle == "front" else rear
            m1 = min(axle / g, inp.em1_max_regen_torque_nm)
            m2 = 0.0
            m1, m2 = self._charge_limit(inp, m1, m2)
            if p.single_axle == "front":
                return -m1, 0.0, front - m1 * g, rear
            return -m1, 0.0, front, rear - m1 * g
        m1 = min(rear / g, inp.em1_max_regen_torque_nm)  # EM1 rear
        m2 = min(front / g, inp.em2_max_regen_torque_nm)  # EM2 front
        m1, m2 = self._charge_limit(inp, m1, m2)
        return -m1, -m2, front - m2 * g, rear - m1 * g

    def _charge_limit(self, inp: VcuInputs, m1: float, m2: float) -> tuple[float, float]:
        """Scale regen torques (magnitudes) so that mechanical regen power stays within the
        BMS charge power (conservative: generated electrical power is below mechanical)."""
        omega = max(inp.em1_speed_rpm, inp.em2_speed_rpm) * self._rad_s_per_rpm
        p_chg = inp.pack_voltage_v * inp.max_charge_current_a
        p = (m1 + m2) * omega
        if p > p_chg and p > 0.0:
            s = p_chg / p
            return m1 * s, m2 * s
        return m1, m2
