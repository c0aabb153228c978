"""The vehicle on the dynamometer: driver robot, MCUs and motors, BMS and pack, brakes, body.

``Plant.sense`` gives what the plant's nodes report for step k (the driver robot acts first);
``Plant.step`` applies the VCU's commands for the step and advances the state by ``dt_s``.
Both are pure: the state is an immutable value passed in and returned.

The plant links against no VCU: it publishes a ``NodeReport`` and takes any ``VcuCommand``
(an object with the four command fields), both named as the DBC signals that carry them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple, Protocol

import numpy as np

from calib.maps import RPM_TO_RAD_S
from plant.battery import Battery, BatteryParams
from plant.brakes import BrakeParams, fallback_hydraulic
from plant.driver import DriverCommand, DriverParams, DriverState, driver_step
from plant.motor_map import MotorModel
from plant.vehicle import KMH_PER_MPS, VehicleParams, dynamics_step

Powertrain = Literal["dual", "single"]


@dataclass(frozen=True)
class PlantParams:
    """Everything the plant is made of; one instance per vehicle configuration."""

    vehicle: VehicleParams
    motor: MotorModel  # one of the two identical motors (dual) or the base of the doubled one
    battery: BatteryParams
    brakes: BrakeParams
    driver: DriverParams
    powertrain: Powertrain = "dual"
    single_axle: Literal["rear", "front"] = "rear"
    dt_s: float = 0.1


@dataclass(slots=True)
class PlantState:
    """State between steps."""

    k: int
    speed_mps: float
    distance_m: float
    soc: float
    driver: DriverState
    voltage_v: float
    current_a: float


@dataclass(slots=True)
class NodeReport:
    """What the driver robot, MCUs and BMS publish at the start of a step; each field is named
    as the DBC signal that carries it (the names the VCU reads them by)."""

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


class VcuCommand(Protocol):
    """What the MCUs and the brake controller take from the VCU's frames (VCU_TorqueCmd,
    VCU_BrakeCmd): any object with these fields, e.g. the VCU's own outputs."""

    @property
    def em1_torque_cmd_nm(self) -> float: ...  # signed, < 0 regenerating
    @property
    def em2_torque_cmd_nm(self) -> float: ...
    @property
    def hyd_brake_front_nm(self) -> float: ...  # friction brake request at the front wheels
    @property
    def hyd_brake_rear_nm(self) -> float: ...


@dataclass(slots=True)
class Sensed:
    """What the plant's nodes report at the start of step k, and the driver's command."""

    driver: DriverCommand
    driver_state: DriverState
    report: NodeReport
    speed_desired_kmh: float  # target at the end of the step


class StepRecord(NamedTuple):
    """Everything that happened in one step (powers are step means, W; torques Nm).

    A named tuple: a run keeps one per step, and a trace is built from them as rows of floats
    without reading them field by field."""

    time_s: float  # end of the step
    speed_desired_kmh: float
    speed_kmh: float
    distance_m: float
    accel_pedal: float
    brake_cmd: float
    em1_torque_nm: float
    em2_torque_nm: float
    em1_speed_rpm: float
    em2_speed_rpm: float
    em1_efficiency: float
    em2_efficiency: float
    em1_power_w: float
    em2_power_w: float
    em1_loss_w: float
    em2_loss_w: float
    drivetrain_loss_w: float
    road_load_power_w: float
    friction_brake_power_w: float
    kinetic_power_w: float
    hyd_brake_front_nm: float
    hyd_brake_rear_nm: float
    battery_power_w: float  # chemical, U_oc I
    battery_joule_w: float
    battery_current_a: float
    battery_voltage_v: float
    soc: float
    brake_fallback: bool


class Plant:
    """The plant for one cycle: parameters, the desired speed at each step, and the road grade."""

    def __init__(
        self,
        params: PlantParams,
        speed_desired_kmh: np.ndarray,
        grade: np.ndarray | float = 0.0,
    ) -> None:
        self.p = params
        self.speed_desired_kmh = np.asarray(speed_desired_kmh, float)
        self.n_steps = len(self.speed_desired_kmh) - 1
        self.grade = np.broadcast_to(np.asarray(grade, float), self.speed_desired_kmh.shape)
        self.battery = Battery(params.battery)
        if params.powertrain == "single":
            self.em1 = params.motor.doubled()
            self.em2: MotorModel | None = None
        else:
            self.em1 = params.motor
            self.em2 = params.motor
        self.n_max = self.em1.envelope.max_speed_rpm  # rpm, both motors: no torque from here
        # Plain lists for the per-step reads (indexing a numpy array costs a scalar object).
        self._vd_kmh: list[float] = self.speed_desired_kmh.tolist()
        self._grade: list[float] = self.grade.tolist()
        veh = params.vehicle
        self._max_brake_n = params.brakes.max_brake_torque_nm / veh.wheel_radius_m

    # -- initial state -----------------------------------------------------------------------
    def initial_state(self, soc0: float) -> PlantState:
        """Standing vehicle at the start of the cycle with the given SOC."""
        return PlantState(0, 0.0, 0.0, soc0, DriverState(), self.battery.ocv_v(soc0), 0.0)

    # -- sensing ------------------------------------------------------------------------------
    def sense(self, s: PlantState) -> Sensed:
        """The driver robot acts on step k; MCUs, BMS and dyno report the state it sees."""
        p = self.p
        k = s.k
        vd_now = self._vd_kmh[k]
        vd_next = self._vd_kmh[min(k + 1, self.n_steps)]
        n = p.vehicle.motor_speed_rpm(s.speed_mps)
        t1_drive, t1_regen = self.em1.envelope.limits_nm(n)
        if self.em2 is self.em1:  # identical motors on one speed: same limits
            t2_drive, t2_regen, n2 = t1_drive, t1_regen, n
        elif self.em2 is not None:
            t2_drive, t2_regen = self.em2.envelope.limits_nm(n)
            n2 = n
        else:
            t2_drive = t2_regen = n2 = 0.0
        veh = p.vehicle
        grade = self._grade[k]
        ff_force = veh.effective_mass_kg * (vd_next - vd_now) / KMH_PER_MPS / p.dt_s
        ff_force += veh.road_load_n(vd_now / KMH_PER_MPS, grade) if vd_now > 0 else 0.0
        max_tractive = veh.wheel_force_n(t1_drive + t2_drive)
        max_brake = self._max_brake_n
        cmd, dstate = driver_step(
            p.driver,
            s.driver,
            vd_next,
            vd_now,
            s.speed_mps * KMH_PER_MPS,
            ff_force,
            max_tractive,
            max_brake,
            p.dt_s,
        )
        i_dis, i_chg = self.battery.current_limits_a(s.soc)
        report = NodeReport(
            accel_pedal=cmd.accel_pedal,
            brake_cmd=cmd.brake_cmd,
            vehicle_speed_kmh=s.speed_mps * KMH_PER_MPS,
            em1_speed_rpm=n,
            em2_speed_rpm=n2,
            em1_max_drive_torque_nm=t1_drive,
            em2_max_drive_torque_nm=t2_drive,
            em1_max_regen_torque_nm=t1_regen,
            em2_max_regen_torque_nm=t2_regen,
            soc=s.soc,
            pack_voltage_v=s.voltage_v,
            pack_current_a=s.current_a,
            max_discharge_current_a=i_dis,
            max_charge_current_a=i_chg,
        )
        return Sensed(cmd, dstate, report, vd_next)

    # -- stepping -----------------------------------------------------------------------------
    def step(
        self, s: PlantState, sensed: Sensed, cmd: VcuCommand | None
    ) -> tuple[PlantState, StepRecord]:
        """Apply the VCU's commands (``None``: invalid or missing, the safe state) for one step.

        MCUs clip each torque command to the envelope at the present speed, and deliver none
        when the step's mean speed reaches the motors' maximum speed; without a valid command
        they hold zero torque and the brake controller brakes hydraulically from the driver's
        brake command.
        """
        p = self.p
        veh = p.vehicle
        inp = sensed.report
        fallback = cmd is None
        if fallback:
            t1 = t2 = 0.0
            hyd_f, hyd_r = fallback_hydraulic(p.brakes, sensed.driver.brake_cmd)
        else:
            t1 = min(max(cmd.em1_torque_cmd_nm, -inp.em1_max_regen_torque_nm),
                     inp.em1_max_drive_torque_nm)  # fmt: skip
            t2 = min(max(cmd.em2_torque_cmd_nm, -inp.em2_max_regen_torque_nm),
                     inp.em2_max_drive_torque_nm)  # fmt: skip
            if self.em2 is None:
                t2 = 0.0
            hyd_f = max(cmd.hyd_brake_front_nm, 0.0)
            hyd_r = max(cmd.hyd_brake_rear_nm, 0.0)
        tractive = veh.wheel_force_n(t1) + veh.wheel_force_n(t2)
        friction = (hyd_f + hyd_r) / veh.wheel_radius_m
        grade = self._grade[s.k]
        dyn = dynamics_step(veh, s.speed_mps, tractive, friction, grade, p.dt_s)
        if (t1 != 0.0 or t2 != 0.0) and veh.motor_speed_rpm(dyn.mean_speed_mps) >= self.n_max:
            # The MCUs' speed limiter: no torque at or above the maximum speed, whatever the
            # limits reported at the start of the step allowed.
            t1 = t2 = tractive = 0.0
            dyn = dynamics_step(veh, s.speed_mps, 0.0, friction, grade, p.dt_s)
        if friction > 0.0 and dyn.friction_brake_n < friction:
            scale = dyn.friction_brake_n / friction
            hyd_f *= scale
            hyd_r *= scale
        n = veh.motor_speed_rpm(dyn.mean_speed_mps)
        omega = n * RPM_TO_RAD_S
        if self.em2 is self.em1:  # identical motors on one speed: one call for both
            pe1, eta1, pe2, eta2 = self.em1.power_and_eta_pair(n, t1, t2)
            n2 = n
        elif self.em2 is not None:
            pe1, eta1 = self.em1.power_and_eta(n, t1)
            pe2, eta2 = self.em2.power_and_eta(n, t2)
            n2 = n
        else:
            pe1, eta1 = self.em1.power_and_eta(n, t1)
            pe2 = eta2 = n2 = 0.0
        mech1 = t1 * omega
        mech2 = t2 * omega
        wheel_motor = tractive * dyn.mean_speed_mps
        bat = self.battery.step(s.soc, pe1 + pe2, p.dt_s)
        new = PlantState(
            k=s.k + 1,
            speed_mps=dyn.speed_mps,
            distance_m=s.distance_m + dyn.distance_m,
            soc=bat.soc,
            driver=sensed.driver_state,
            voltage_v=bat.voltage_v,
            current_a=bat.current_a,
        )
        m_eff = veh.effective_mass_kg
        rec = StepRecord(
            time_s=(s.k + 1) * p.dt_s,
            speed_desired_kmh=sensed.speed_desired_kmh,
            speed_kmh=dyn.speed_mps * KMH_PER_MPS,
            distance_m=new.distance_m,
            accel_pedal=sensed.driver.accel_pedal,
            brake_cmd=sensed.driver.brake_cmd,
            em1_torque_nm=t1,
            em2_torque_nm=t2,
            em1_speed_rpm=n,
            em2_speed_rpm=n2,
            em1_efficiency=eta1,
            em2_efficiency=eta2,
            em1_power_w=pe1,
            em2_power_w=pe2,
            em1_loss_w=pe1 - mech1,
            em2_loss_w=pe2 - mech2,
            drivetrain_loss_w=mech1 + mech2 - wheel_motor,
            road_load_power_w=dyn.road_load_n * dyn.mean_speed_mps,
            friction_brake_power_w=dyn.friction_brake_n * dyn.mean_speed_mps,
            kinetic_power_w=0.5 * m_eff * (dyn.speed_mps**2 - s.speed_mps**2) / p.dt_s,
            hyd_brake_front_nm=hyd_f,
            hyd_brake_rear_nm=hyd_r,
            battery_power_w=bat.chemical_power_w,
            battery_joule_w=bat.joule_loss_w,
            battery_current_a=bat.current_a,
            battery_voltage_v=bat.voltage_v,
            soc=bat.soc,
            brake_fallback=fallback,
        )
        return new, rec
