"""Longitudinal vehicle dynamics (paper eq. 1-3, Table 1) with an energy-exact step."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

KMH_PER_MPS = 3.6


@dataclass(frozen=True)
class VehicleParams:
    """Vehicle body, wheels and transmission (Table 1); both axles share the final drive ratio."""

    mass_kg: float
    wheel_radius_m: float
    frontal_area_m2: float
    drag_coefficient: float
    rolling_resistance: float
    gravity_mps2: float
    rotary_mass_coefficient: float
    final_drive_ratio: float
    transmission_efficiency: float
    #: eta_t when regenerating: "loss" (a loss both ways, T i / (eta_t r)) or "eq3" (the
    #: paper's eq. 3 literally, T i eta_t / r in both directions: the reducer gains in regen)
    regen_transmission: str = "loss"
    #: mass including rotating inertia (rotary mass coefficient x m), kg
    effective_mass_kg: float = field(init=False, repr=False, compare=False)
    _wheel_per_motor: float = field(init=False, repr=False, compare=False)  # i / r, 1/m
    _roll_flat_n: float = field(init=False, repr=False, compare=False)  # rolling, no grade

    def __post_init__(self) -> None:
        # Derived once (the step functions use them every step); same formulas as before.
        set_ = object.__setattr__
        set_(self, "effective_mass_kg", self.rotary_mass_coefficient * self.mass_kg)
        set_(self, "_wheel_per_motor", self.final_drive_ratio / self.wheel_radius_m)
        set_(self, "_roll_flat_n", self.mass_kg * self.gravity_mps2 * self.rolling_resistance)

    def motor_speed_rpm(self, speed_mps: float) -> float:
        """Motor shaft speed for a vehicle speed (no slip, one-speed reducer)."""
        return speed_mps / self.wheel_radius_m * self.final_drive_ratio * 60.0 / (2.0 * math.pi)

    def road_load_n(self, speed_mps: float, grade: float = 0.0) -> float:
        """Air drag (Cd A v^2 / 21.15, v in km/h), rolling and climbing resistance, in N."""
        if grade == 0.0:  # flat road (most cycles): cos 0 = 1 and sin 0 = 0 exactly
            roll, climb = self._roll_flat_n, 0.0
        else:
            theta = math.atan(grade)
            roll = self.mass_kg * self.gravity_mps2 * self.rolling_resistance * math.cos(theta)
            climb = self.mass_kg * self.gravity_mps2 * math.sin(theta)
        if speed_mps <= 0.0:
            return climb
        v_kmh = speed_mps * KMH_PER_MPS
        aero = self.drag_coefficient * self.frontal_area_m2 * v_kmh * v_kmh / 21.15
        return aero + roll + climb

    def wheel_force_n(self, motor_torque_nm: float) -> float:
        """Tractive force of one motor at the wheels: x eta_t when driving, / eta_t when
        regenerating (x eta_t with ``regen_transmission = "eq3"``)."""
        g = self._wheel_per_motor
        if motor_torque_nm >= 0.0 or self.regen_transmission == "eq3":
            return motor_torque_nm * g * self.transmission_efficiency
        return motor_torque_nm * g / self.transmission_efficiency


@dataclass(slots=True)
class DynamicsStep:
    """One step of the vehicle: speeds, distance, and the forces actually applied."""

    speed_mps: float  # at the end of the step
    mean_speed_mps: float
    distance_m: float  # travelled in this step
    accel_mps2: float
    road_load_n: float  # resisting force actually applied
    friction_brake_n: float  # friction brake force actually applied


def dynamics_step(
    p: VehicleParams,
    speed_mps: float,
    tractive_n: float,
    friction_brake_n: float,
    grade: float,
    dt_s: float,
) -> DynamicsStep:
    """Advance the speed by one explicit step; forces are held over the step.

    Work is accounted with the step's mean speed, so that tractive work equals kinetic energy
    change plus road load and friction work exactly. A vehicle that would roll backwards is
    stopped: the friction brake (then rolling resistance) is reduced to the force that stops it.
    """
    road = p.road_load_n(speed_mps, grade)
    m_eff = p.effective_mass_kg
    accel = (tractive_n - road - friction_brake_n) / m_eff
    v_next = speed_mps + accel * dt_s
    if v_next < 0.0:
        # Hold at standstill: resisting forces only as large as needed to stop.
        needed = tractive_n + m_eff * speed_mps / dt_s  # total resisting force that stops exactly
        fr = min(friction_brake_n, max(needed - road, 0.0))
        road = needed - fr if needed - fr < road else road
        accel = (tractive_n - road - fr) / m_eff
        friction_brake_n = fr
        v_next = max(speed_mps + accel * dt_s, 0.0)
    v_mean = 0.5 * (speed_mps + v_next)
    return DynamicsStep(v_next, v_mean, v_mean * dt_s, accel, road, friction_brake_n)
