"""Motor efficiency map and torque envelope (paper eq. 6-8) as calibration data, with their
compiled lookups: data in, numbers out.

The map is a speed x torque table of efficiencies (fraction), bilinearly interpolated and clamped
at its edges. The torque envelope ends at the motor's maximum speed: no drive or regen torque at
or above it, and a linear taper to zero over the last stretch below it (from the envelope's last
data point, or from ``taper_rpm`` below the maximum speed, whichever is lower), so the limit has
no step that would make a vehicle at its top speed chatter across it. Efficiencies are not looked
up there with torque; between the map's last speed row and the maximum speed they are clamped.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np

from calib.interp import bilinear, interp1

RPM_TO_RAD_S = 2.0 * np.pi / 60.0


@numba.njit(cache=True)
def electrical_power_w(speed_axis: np.ndarray, torque_axis: np.ndarray, table: np.ndarray,
                       speed_rpm: float, torque_nm: float) -> tuple[float, float]:  # fmt: skip
    """(DC power, efficiency) of one motor (eq. 7-8): P = T w / eta motoring, T w eta
    generating; (0, 0) at T = 0 (an idle motor costs nothing, as in eq. 15)."""
    if torque_nm == 0.0:
        return 0.0, 0.0
    mech = torque_nm * speed_rpm * (2.0 * np.pi / 60.0)
    eta = bilinear(speed_axis, torque_axis, table, speed_rpm, torque_nm)
    if torque_nm > 0.0:
        return mech / eta, eta
    return mech * eta, eta


@numba.njit(cache=True)
def electrical_power_pair_w(speed_axis: np.ndarray, torque_axis: np.ndarray, table: np.ndarray,
                            speed_rpm: float, torque1_nm: float,
                            torque2_nm: float) -> tuple[float, float, float, float]:  # fmt: skip
    """``electrical_power_w`` of two motors with this map at one speed: (P1, eta1, P2, eta2)."""
    p1, e1 = electrical_power_w(speed_axis, torque_axis, table, speed_rpm, torque1_nm)
    p2, e2 = electrical_power_w(speed_axis, torque_axis, table, speed_rpm, torque2_nm)
    return p1, e1, p2, e2


@dataclass(frozen=True)
class EfficiencyMap:
    """Efficiency (fraction in (0, 1]) over speed (rpm, ascending) x torque (Nm, ascending)."""

    speed_rpm: np.ndarray
    torque_nm: np.ndarray
    efficiency: np.ndarray  # shape (len(speed_rpm), len(torque_nm))

    def __post_init__(self) -> None:
        for name in ("speed_rpm", "torque_nm", "efficiency"):
            object.__setattr__(self, name, np.ascontiguousarray(getattr(self, name), float))

    def scaled(self, speed_scale: float, torque_scale: float) -> EfficiencyMap:
        """The map resized ADVISOR-style: both axes multiplied, efficiencies unchanged."""
        return EfficiencyMap(
            self.speed_rpm * speed_scale, self.torque_nm * torque_scale, self.efficiency
        )

    def eta(self, speed_rpm: float, torque_nm: float) -> float:
        """Efficiency at one operating point (bilinear, clamped)."""
        return bilinear(self.speed_rpm, self.torque_nm, self.efficiency, speed_rpm, torque_nm)

    def power_w(self, speed_rpm: float, torque_nm: float) -> float:
        """DC electrical power at one operating point (eq. 8)."""
        return electrical_power_w(
            self.speed_rpm, self.torque_nm, self.efficiency, speed_rpm, torque_nm
        )[0]

    def eta_grid(self, speed_rpm: np.ndarray, torque_nm: np.ndarray) -> np.ndarray:
        """Vectorised efficiency for arrays of operating points (same shape)."""
        s = np.broadcast_arrays(np.asarray(speed_rpm, float), np.asarray(torque_nm, float))
        out = np.empty(s[0].shape)
        flat_n, flat_t, flat_o = s[0].ravel(), s[1].ravel(), out.ravel()
        _eta_many(self.speed_rpm, self.torque_nm, self.efficiency, flat_n, flat_t, flat_o)
        return out


@numba.njit(cache=True)
def _eta_many(sa, ta, tab, n, t, out):  # pragma: no cover - compiled
    for k in range(n.shape[0]):
        out[k] = bilinear(sa, ta, tab, n[k], t[k])


@numba.njit(cache=True)
def speed_limited(axis: np.ndarray, values: np.ndarray, taper_from_rpm: float,
                  max_speed_rpm: float, speed_rpm: float) -> float:  # fmt: skip
    """``interp1`` of a torque limit at |speed|, tapered linearly from ``taper_from_rpm`` to zero
    at ``max_speed_rpm`` and zero at and above it."""
    n = abs(speed_rpm)
    if n >= max_speed_rpm:
        return 0.0
    t = interp1(axis, values, n)
    if n > taper_from_rpm:
        t *= (max_speed_rpm - n) / (max_speed_rpm - taper_from_rpm)
    return t


@numba.njit(cache=True)
def speed_limited_pair(axis: np.ndarray, drive: np.ndarray, regen: np.ndarray,
                       taper_from_rpm: float, max_speed_rpm: float,
                       speed_rpm: float) -> tuple[float, float]:  # fmt: skip
    """``speed_limited`` of the drive and the regen limit at once (one call per step)."""
    return (speed_limited(axis, drive, taper_from_rpm, max_speed_rpm, speed_rpm),
            speed_limited(axis, regen, taper_from_rpm, max_speed_rpm, speed_rpm))  # fmt: skip


@dataclass(frozen=True)
class TorqueEnvelope:
    """Speed-dependent torque limits of one motor (magnitudes, Nm) at speed (rpm).

    Both limits are zero at and above ``max_speed_rpm`` (default: the last speed point) and
    fall linearly to zero from ``taper_from_rpm``: the lower of the last speed point and
    ``max_speed_rpm - taper_rpm`` (a speed limiter's ramp; data ending earlier taper from there).
    """

    speed_rpm: np.ndarray
    max_drive_nm: np.ndarray
    max_regen_nm: np.ndarray
    max_speed_rpm: float = float("nan")
    taper_rpm: float = 0.0
    taper_from_rpm: float = field(init=False)  # where the limits start falling to zero

    def __post_init__(self) -> None:
        for name in ("speed_rpm", "max_drive_nm", "max_regen_nm"):
            object.__setattr__(self, name, np.ascontiguousarray(getattr(self, name), float))
        if not np.isfinite(self.max_speed_rpm):
            object.__setattr__(self, "max_speed_rpm", float(self.speed_rpm[-1]))
        if not 0.0 <= self.taper_rpm < self.max_speed_rpm:
            raise ValueError(f"taper_rpm {self.taper_rpm:g}: expected 0 <= taper < max speed")
        start = min(float(self.speed_rpm[-1]), self.max_speed_rpm - self.taper_rpm)
        object.__setattr__(self, "taper_from_rpm", start)

    def drive_limit_nm(self, speed_rpm: float) -> float:
        """Maximum drive (discharge) torque at this speed (0 at and above the maximum speed)."""
        return speed_limited(self.speed_rpm, self.max_drive_nm, self.taper_from_rpm,
                             self.max_speed_rpm, speed_rpm)  # fmt: skip

    def regen_limit_nm(self, speed_rpm: float) -> float:
        """Maximum regenerative (charge) torque magnitude at this speed (0 at and above the
        maximum speed)."""
        return speed_limited(self.speed_rpm, self.max_regen_nm, self.taper_from_rpm,
                             self.max_speed_rpm, speed_rpm)  # fmt: skip

    def limits_nm(self, speed_rpm: float) -> tuple[float, float]:
        """(drive, regen) limits at this speed: ``drive_limit_nm`` and ``regen_limit_nm``."""
        return speed_limited_pair(self.speed_rpm, self.max_drive_nm, self.max_regen_nm,
                                  self.taper_from_rpm, self.max_speed_rpm, speed_rpm)  # fmt: skip

    def drive_limits_nm(self, speed_rpm: np.ndarray) -> np.ndarray:
        """``drive_limit_nm`` over an array of speeds (the same compiled scalar function)."""
        n = np.asarray(speed_rpm, float)
        return np.array([self.drive_limit_nm(x) for x in n.ravel()]).reshape(n.shape)
