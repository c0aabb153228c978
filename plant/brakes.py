"""Brake system: fixed front/rear distribution and the brake controller's fallback."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class BrakeParams:
    """Brake distribution and limits shared by the brake controller and the VCU's calibration."""

    front_share: float  # beta: share of the braking torque on the front axle (ECE R13-H band)
    max_brake_torque_nm: float  # G_brk: wheel braking torque at full brake command
    regen_min_speed_kmh: float  # below this, hydraulic only
    hydraulic_only_decel_mps2: float  # above this demanded deceleration, hydraulic only


def split_axles(p: BrakeParams, wheel_torque_nm: float) -> tuple[float, float]:
    """(front, rear) wheel braking torque for a total, by the fixed front share."""
    front = p.front_share * wheel_torque_nm
    return front, wheel_torque_nm - front


def fallback_hydraulic(p: BrakeParams, brake_cmd: float) -> tuple[float, float]:
    """Brake controller without a valid VCU request: the brake command, all hydraulic."""
    return split_axles(p, max(0.0, min(1.0, brake_cmd)) * p.max_brake_torque_nm)
