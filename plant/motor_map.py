"""Motor efficiency map and torque envelope (paper eq. 6-8): data in, numbers out.

The map is a speed x torque table of efficiencies (fraction), bilinearly interpolated and clamped
at its edges. The hot lookups are compiled with numba because the torque split optimisers call
them about a hundred times per VCU step.

The torque envelope ends at the motor's maximum speed: no drive or regen torque at or above it,
and a linear taper to zero over the last stretch below it (from the envelope's last data point,
or from ``taper_rpm`` below the maximum speed, whichever is lower), so the limit has no step
that would make a vehicle at its top speed chatter across it. Efficiencies are not looked up
there with torque; between the map's last speed row and the maximum speed they are clamped.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numba
import numpy as np

RPM_TO_RAD_S = 2.0 * np.pi / 60.0


@numba.njit(cache=True, inline="always")
def _segment(axis: np.ndarray, x: float) -> tuple[int, float]:
    """Index i and fraction f with x = axis[i] + f (axis[i+1]-axis[i]), clamped to the axis."""
    n = axis.shape[0]
    if x <= axis[0]:
        return 0, 0.0
    if x >= axis[n - 1]:
        return n - 2, 1.0
    lo, hi = 0, n - 1
    while hi - lo > 1:
        mid = (lo + hi) >> 1
        if axis[mid] <= x:
            lo = mid
        else:
            hi = mid
    return lo, (x - axis[lo]) / (axis[lo + 1] - axis[lo])


@numba.njit(cache=True)
def bilinear(speed_axis: np.ndarray, torque_axis: np.ndarray, table: np.ndarray,
             speed_rpm: float, torque_nm: float) -> float:  # fmt: skip
    """Bilinear interpolation of ``table[speed, torque]``, clamped at the edges."""
    i, fi = _segment(speed_axis, speed_rpm)
    j, fj = _segment(torque_axis, torque_nm)
    a = table[i, j] + fj * (table[i, j + 1] - table[i, j])
    b = table[i + 1, j] + fj * (table[i + 1, j + 1] - table[i + 1, j])
    return a + fi * (b - a)


@numba.njit(cache=True)
def interp1(axis: np.ndarray, values: np.ndarray, x: float) -> float:
    """Linear interpolation of ``values(axis)`` at x, clamped at the ends."""
    i, f = _segment(axis, x)
    return values[i] + f * (values[i + 1] - values[i])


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

    def drive_limits_nm(self, speed_rpm: np.ndarray) -> np.ndarray:
        """``drive_limit_nm`` over an array of speeds (the same compiled scalar function)."""
        n = np.asarray(speed_rpm, float)
        return np.array([self.drive_limit_nm(x) for x in n.ravel()]).reshape(n.shape)


@dataclass(frozen=True)
class MotorModel:
    """One PMSM with its controller: efficiency map plus torque envelope (paper Table 2)."""

    efficiency_map: EfficiencyMap
    envelope: TorqueEnvelope
    drag_loss_w_per_krpm: float = 0.0  # optional spin loss of an unpowered motor (off: paper)

    def power_and_eta(self, speed_rpm: float, torque_nm: float) -> tuple[float, float]:
        """(DC power W, efficiency) at an operating point, with the optional spin loss of an
        unpowered motor (efficiency 0 when idle)."""
        m = self.efficiency_map
        p, eta = electrical_power_w(m.speed_rpm, m.torque_nm, m.efficiency, speed_rpm, torque_nm)
        if torque_nm == 0.0:
            p += self.drag_loss_w_per_krpm * speed_rpm / 1000.0
        return p, eta

    def doubled(self) -> MotorModel:
        """A motor of double rating: the same map with its torque axis doubled (``single``)."""
        m = self.efficiency_map
        e = self.envelope
        return MotorModel(
            EfficiencyMap(m.speed_rpm, m.torque_nm * 2.0, m.efficiency),
            replace(e, max_drive_nm=e.max_drive_nm * 2.0, max_regen_nm=e.max_regen_nm * 2.0),
            self.drag_loss_w_per_krpm * 2.0,
        )


def etg029_like(
    base_map: EfficiencyMap,
    base_limits_speed_rpm: np.ndarray,
    base_max_drive_nm: np.ndarray,
    base_max_regen_nm: np.ndarray,
    *,
    max_speed_rpm: float,
    peak_torque_nm: float,
    peak_power_kw: float,
    drag_loss_w_per_krpm: float = 0.0,
    speed_taper_fraction: float = 0.02,
    envelope_points: int = 151,
) -> MotorModel:
    """Scale a measured map to a target envelope (speed by max speed, torque by peak torque).

    The drive envelope is ``min(peak torque, peak power / omega)``; the regen envelope is the base
    map's regen curve scaled by the same two factors, and also kept within peak power. Both end
    at ``max_speed_rpm``: zero there, falling linearly to zero over the last
    ``speed_taper_fraction`` of it (2 %: 150 rpm below 7500 rpm), the speed limiter's ramp.
    """
    speed_scale = max_speed_rpm / float(np.max(base_map.speed_rpm))
    torque_scale = peak_torque_nm / float(np.max(base_max_drive_nm))
    emap = base_map.scaled(speed_scale, torque_scale)
    n = np.linspace(0.0, max_speed_rpm, envelope_points)
    omega = np.maximum(n * RPM_TO_RAD_S, 1e-9)
    drive = np.minimum(peak_torque_nm, peak_power_kw * 1e3 / omega)
    regen_base = np.interp(n / speed_scale, base_limits_speed_rpm, base_max_regen_nm) * torque_scale
    regen = np.minimum(regen_base, peak_power_kw * 1e3 / omega)
    env = TorqueEnvelope(n, drive, regen, max_speed_rpm, speed_taper_fraction * max_speed_rpm)
    return MotorModel(emap, env, drag_loss_w_per_krpm)
