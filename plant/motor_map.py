"""The plant's motors: one PMSM with its controller built on a calibration map and envelope
(``calib.maps``), and the scaling of a measured map to the paper's motor (Table 2).

The envelope is what the MCU reports and enforces (``plant.model``); the motor's DC power comes
from the map (eq. 7-8), plus an optional spin loss of an unpowered motor.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from calib.maps import (
    RPM_TO_RAD_S,
    EfficiencyMap,
    TorqueEnvelope,
    electrical_power_pair_w,
    electrical_power_w,
)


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
            p += self._spin_loss_w(speed_rpm)
        return p, eta

    def _spin_loss_w(self, speed_rpm: float) -> float:
        """The optional spin loss of an unpowered motor at this speed."""
        return self.drag_loss_w_per_krpm * speed_rpm / 1000.0

    def power_and_eta_pair(
        self, speed_rpm: float, torque1_nm: float, torque2_nm: float
    ) -> tuple[float, float, float, float]:
        """``power_and_eta`` of two motors of this model at one speed, (P1, eta1, P2, eta2):
        the two motors of one axle speed in a single compiled call."""
        m = self.efficiency_map
        p1, e1, p2, e2 = electrical_power_pair_w(
            m.speed_rpm, m.torque_nm, m.efficiency, speed_rpm, torque1_nm, torque2_nm
        )
        if torque1_nm == 0.0:
            p1 += self._spin_loss_w(speed_rpm)
        if torque2_nm == 0.0:
            p2 += self._spin_loss_w(speed_rpm)
        return p1, e1, p2, e2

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
