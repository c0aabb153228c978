"""Drive cycles: a speed trace over time, speed caps, and interpolation to the simulation step."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Cycle:
    """A desired-speed trace (``time_s`` ascending from 0, ``speed_kmh`` >= 0)."""

    name: str
    time_s: np.ndarray
    speed_kmh: np.ndarray
    phases: tuple[tuple[str, float, float], ...] = field(default=())  # (name, start_s, end_s)

    @property
    def duration_s(self) -> float:
        """Duration of the trace."""
        return float(self.time_s[-1] - self.time_s[0])

    @property
    def distance_km(self) -> float:
        """Distance of the trace (trapezoidal integration)."""
        return float(np.trapezoid(self.speed_kmh, self.time_s) / 3600.0)

    def at_step(self, dt_s: float) -> np.ndarray:
        """Desired speed at t = 0, dt, 2 dt, ... up to the end, linearly interpolated."""
        n = int(round(self.duration_s / dt_s)) + 1
        t = self.time_s[0] + np.arange(n) * dt_s
        return np.interp(t, self.time_s, self.speed_kmh)


def cap_clip(cycle: Cycle, cap_kmh: float) -> Cycle:
    """Speed capped by clipping, without compensation (what the paper did at 85 km/h)."""
    return Cycle(
        f"{cycle.name}@{cap_kmh:g}",
        cycle.time_s.copy(),
        np.minimum(cycle.speed_kmh, cap_kmh),
        cycle.phases,
    )


def cap_keep_distance(cycle: Cycle, cap_kmh: float) -> Cycle:
    """Capped-speed procedure of GTR 15 Annex 1: clip, then add seconds at the cap per phase.

    In each phase the distance lost by clipping is made up by driving extra seconds at the cap
    speed, inserted where the phase's capped section ends; the trace must be at 1 Hz.
    """
    dt = np.diff(cycle.time_s)
    if not np.allclose(dt, 1.0):
        raise ValueError("the distance-keeping cap needs a 1 Hz cycle")
    phases = cycle.phases or ((cycle.name, float(cycle.time_s[0]), float(cycle.time_s[-1])),)
    pieces: list[np.ndarray] = []
    new_phases = []
    t0 = 0.0
    for i, (pname, start, end) in enumerate(phases):
        last = i == len(phases) - 1
        sel = (cycle.time_s >= start) & ((cycle.time_s <= end) if last else (cycle.time_s < end))
        v = cycle.speed_kmh[sel]
        if i > 0:
            # Phases share their boundary sample in the distance: use the previous sample too.
            v_full = np.concatenate([[cycle.speed_kmh[np.argmax(sel) - 1]], v])
        else:
            v_full = v
        clipped_full = np.minimum(v_full, cap_kmh)
        lost_km = (np.trapezoid(v_full) - np.trapezoid(clipped_full)) / 3600.0
        extra = int(round(lost_km * 3600.0 / cap_kmh)) if lost_km > 0 else 0
        vc = np.minimum(v, cap_kmh)
        if extra:
            capped_idx = np.flatnonzero(v >= cap_kmh)
            cut = int(capped_idx[-1]) + 1
            vc = np.concatenate([vc[:cut], np.full(extra, cap_kmh), vc[cut:]])
        pieces.append(vc)
        new_phases.append((pname, t0, t0 + len(vc)))
        t0 += len(vc)
    speed = np.concatenate(pieces)
    time = np.arange(len(speed), dtype=float)
    return Cycle(f"{cycle.name}@{cap_kmh:g}+dist", time, speed, tuple(new_phases))
