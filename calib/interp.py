"""Compiled table lookups: the segment of an axis a value falls in, 1-D and 2-D interpolation.

Clamped at the edges of the axes. Compiled with numba because the torque split optimisers call
them about a hundred times per VCU step; ``segment`` is inlined into its callers.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, inline="always")
def segment(axis: np.ndarray, x: float) -> tuple[int, float]:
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
    i, fi = segment(speed_axis, speed_rpm)
    j, fj = segment(torque_axis, torque_nm)
    a = table[i, j] + fj * (table[i, j + 1] - table[i, j])
    b = table[i + 1, j] + fj * (table[i + 1, j + 1] - table[i + 1, j])
    return a + fi * (b - a)


@numba.njit(cache=True)
def interp1(axis: np.ndarray, values: np.ndarray, x: float) -> float:
    """Linear interpolation of ``values(axis)`` at x, clamped at the ends."""
    i, f = segment(axis, x)
    return values[i] + f * (values[i + 1] - values[i])


@numba.njit(cache=True)
def interp1_pair(axis: np.ndarray, values_a: np.ndarray, values_b: np.ndarray,
                 x: float) -> tuple[float, float]:  # fmt: skip
    """``interp1`` of two tables on the same axis at x (one lookup of the segment)."""
    i, f = segment(axis, x)
    return (values_a[i] + f * (values_a[i + 1] - values_a[i]),
            values_b[i] + f * (values_b[i + 1] - values_b[i]))  # fmt: skip
