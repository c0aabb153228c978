"""Battery pack and BMS: Rint model with OCV(SOC) and R(SOC) tables (paper eq. 9-11, Table 3)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from calib.interp import interp1, interp1_pair


@dataclass(frozen=True)
class BatteryParams:
    """LiFePO4 pack: cells in series, capacity, cell OCV and pack resistance tables over SOC."""

    capacity_ah: float
    cells_in_series: int
    soc_points: tuple[float, ...]
    cell_ocv_v: tuple[float, ...]
    pack_resistance_ohm: tuple[float, ...]
    max_discharge_current_a: float
    max_charge_current_a: float
    soc_min: float = 0.0
    soc_max: float = 1.0


@dataclass(slots=True)
class BatteryStep:
    """Result of one battery step: current (> 0 discharging), terminal voltage, chemical power."""

    current_a: float
    voltage_v: float
    ocv_v: float
    resistance_ohm: float
    chemical_power_w: float  # U_oc * I, > 0 discharging
    joule_loss_w: float  # I^2 R
    soc: float  # after the step


class Battery:
    """Rint pack: P_terminal = U_oc I - I^2 R solved exactly for I, SOC by coulomb counting."""

    def __init__(self, params: BatteryParams) -> None:
        self.params = params
        self._soc = np.asarray(params.soc_points, float)
        self._ocv = np.asarray(params.cell_ocv_v, float) * params.cells_in_series
        self._r = np.asarray(params.pack_resistance_ohm, float)
        self._coulomb_as = 3600.0 * params.capacity_ah  # pack charge, A s

    def ocv_v(self, soc: float) -> float:
        """Pack open-circuit voltage at this SOC."""
        return interp1(self._soc, self._ocv, soc)

    def resistance_ohm(self, soc: float) -> float:
        """Pack internal resistance at this SOC."""
        return interp1(self._soc, self._r, soc)

    def step(self, soc: float, terminal_power_w: float, dt_s: float) -> BatteryStep:
        """Draw ``terminal_power_w`` (> 0 discharging) for ``dt_s`` seconds from ``soc``.

        Eq. 9-10 as one quadratic, R I^2 - U_oc I + P = 0; a demand beyond the pack's maximum
        power (U_oc^2 / 4R) is capped there rather than producing a complex current.
        """
        u_oc, r = interp1_pair(self._soc, self._ocv, self._r, soc)  # ocv_v, resistance_ohm
        disc = u_oc * u_oc - 4.0 * r * terminal_power_w
        if disc < 0.0:
            disc = 0.0
        current = (u_oc - math.sqrt(disc)) / (2.0 * r) if r > 0 else terminal_power_w / u_oc
        new_soc = soc - current * dt_s / self._coulomb_as
        return BatteryStep(
            current_a=current,
            voltage_v=u_oc - current * r,
            ocv_v=u_oc,
            resistance_ohm=r,
            chemical_power_w=u_oc * current,
            joule_loss_w=current * current * r,
            soc=new_soc,
        )

    def current_limits_a(self, soc: float) -> tuple[float, float]:
        """BMS limits (discharge, charge) in A: zero discharge at soc_min, zero charge at soc_max."""
        p = self.params
        dis = p.max_discharge_current_a if soc > p.soc_min else 0.0
        chg = p.max_charge_current_a if soc < p.soc_max else 0.0
        return dis, chg
