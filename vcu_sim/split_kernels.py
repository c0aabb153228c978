"""Compiled kernels of the torque split layer: the fitness (eq. 15/21) and the optimisers.

All randomness comes in as arrays drawn by the caller's seeded generator, so the kernels are
pure functions and a run repeats exactly.
"""

from __future__ import annotations

import numba
import numpy as np

from calib.interp import bilinear, segment


@numba.njit(cache=True)
def speed_row(sa, tab, n):  # pragma: no cover - compiled
    """The map's efficiencies over its torque axis at speed n (bilinear = rows, then torque)."""
    i, f = segment(sa, n)
    return tab[i] + f * (tab[i + 1] - tab[i])


@numba.njit(cache=True)
def fitness_rows(ta, row1, row2, n1, n2, td, alpha):  # pragma: no cover - compiled
    """``fitness`` with the two motors' speed rows precomputed (same result, half the work)."""
    t2 = alpha * td
    t1 = td - t2
    w1 = max(n1, 1.0)
    w2 = max(n2, 1.0)
    p = 0.0
    if t2 > 0.0:
        j, f = segment(ta, t2)
        p += t2 * w2 / (row2[j] + f * (row2[j + 1] - row2[j]))
    if t1 > 0.0:
        j, f = segment(ta, t1)
        p += t1 * w1 / (row1[j] + f * (row1[j + 1] - row1[j]))
    if p <= 0.0:
        return 0.0
    return (t1 * w1 + t2 * w2) / p


@numba.njit(cache=True)
def input_power(sa, ta, tab, n1, n2, td, alpha):  # pragma: no cover - compiled
    """Electrical input of both motors for a split (eq. 15's denominator, power form).

    An idle motor (zero torque) costs nothing, as in the paper's eq. 15.
    """
    t2 = alpha * td
    t1 = td - t2
    w1 = max(n1, 1.0)
    w2 = max(n2, 1.0)
    p = 0.0
    if t2 > 0.0:
        p += t2 * w2 / bilinear(sa, ta, tab, n2, t2)
    if t1 > 0.0:
        p += t1 * w1 / bilinear(sa, ta, tab, n1, t1)
    return p


@numba.njit(cache=True)
def fitness(sa, ta, tab, n1, n2, td, alpha):  # pragma: no cover - compiled
    """Total efficiency of the two motors (eq. 21): output over input power."""
    t2 = alpha * td
    t1 = td - t2
    out = t1 * max(n1, 1.0) + t2 * max(n2, 1.0)
    p = input_power(sa, ta, tab, n1, n2, td, alpha)
    if p <= 0.0:
        return 0.0
    return out / p


@numba.njit(cache=True)
def exhaustive(sa, ta, tab, n1, n2, td, lo, hi, step):  # pragma: no cover - compiled
    """Best alpha on a grid of ``step`` over [lo, hi] (both ends included)."""
    m = int(np.ceil((hi - lo) / step - 1e-9))
    row1 = speed_row(sa, tab, n1)
    row2 = row1 if n2 == n1 else speed_row(sa, tab, n2)
    best_a = lo
    best_f = fitness_rows(ta, row1, row2, n1, n2, td, lo)
    for i in range(1, m + 1):
        a = lo + i * step
        if a > hi:
            a = hi
        f = fitness_rows(ta, row1, row2, n1, n2, td, a)
        if f > best_f:
            best_f = f
            best_a = a
    return best_a, best_f


@numba.njit(cache=True)
def swarm(sa, ta, tab, n1, n2, td, lo, hi, adaptive, range_ends, coef, size, maxgen, rand,
          hist_gbest, hist_fit):  # fmt: skip  # pragma: no cover - compiled
    """Particle swarm over alpha in [lo, hi]; ``adaptive`` selects ANLPSO, else standard PSO.

    ANLPSO (eq. 16-21): stratified initial positions (eq. 17/20), inertia falling from w_max to
    w_min as sqrt of progress (eq. 18), learning factors adapted to each particle's fitness
    (eq. 19). Standard PSO: uniform random initial positions, constant inertia ``w_max`` and
    constant c1 = ``c1_min``, c2 = ``c_sum - c1_min``. Velocities are clamped to
    [v_min, v_max] and positions to [lo, hi]. ``coef`` is (w_max, w_min, c1_min, c1_max, c_sum,
    v_min, v_max); ``rand`` holds 2 size + 2 maxgen size uniforms in [0, 1): initial positions,
    initial velocities, then r1 and r2 per iteration. ``range_ends`` (strategy ``anlpso_bounds``,
    ours) also offers alpha = lo and hi once as gBest candidates. Writes gBest and its fitness
    per iteration.
    """
    w_max, w_min, c1_min, c1_max, c_sum, v_min, v_max = (
        coef[0], coef[1], coef[2], coef[3], coef[4], coef[5], coef[6])  # fmt: skip
    r1_at = 2 * size
    r2_at = 2 * size + maxgen * size
    row1 = speed_row(sa, tab, n1)
    row2 = row1 if n2 == n1 else speed_row(sa, tab, n2)
    span = hi - lo
    pos = np.empty(size)
    vel = np.empty(size)
    fit = np.empty(size)
    pbest = np.empty(size)
    pbest_f = np.empty(size)
    for i in range(size):
        if adaptive:
            pos[i] = lo + (i + rand[i]) * span / size
        else:
            pos[i] = lo + rand[i] * span
        vel[i] = v_min + rand[size + i] * (v_max - v_min)
        fit[i] = fitness_rows(ta, row1, row2, n1, n2, td, pos[i])
        pbest[i] = pos[i]
        pbest_f[i] = fit[i]
    g = 0
    for i in range(1, size):
        if pbest_f[i] > pbest_f[g]:
            g = i
    gbest = pbest[g]
    gbest_f = pbest_f[g]
    if range_ends:
        # The ends of the range are the single-motor and the limit split: candidates for gBest.
        for a in (lo, hi):
            f = fitness_rows(ta, row1, row2, n1, n2, td, a)
            if f > gbest_f:
                gbest_f = f
                gbest = a
    for t in range(maxgen):
        if adaptive:
            prog = t / (maxgen - 1) if maxgen > 1 else 1.0
            w = w_max + np.sqrt(prog) * (w_min - w_max)
            f_min = fit[0]
            f_avg = 0.0
            for i in range(size):
                f_avg += fit[i]
                if fit[i] < f_min:
                    f_min = fit[i]
            f_avg /= size
        else:
            w = w_max
            f_min = 0.0
            f_avg = 0.0
        for i in range(size):
            if adaptive and fit[i] < f_avg and f_avg > f_min:
                c1 = c1_max - (c1_max - c1_min) * (fit[i] - f_min) / (f_avg - f_min)
            else:
                c1 = c1_min
            c2 = c_sum - c1
            r1 = rand[r1_at + t * size + i]
            r2 = rand[r2_at + t * size + i]
            v = w * vel[i] + c1 * r1 * (pbest[i] - pos[i]) + c2 * r2 * (gbest - pos[i])
            if v > v_max:
                v = v_max
            elif v < v_min:
                v = v_min
            vel[i] = v
            p = pos[i] + v
            if p > hi:
                p = hi
            elif p < lo:
                p = lo
            pos[i] = p
            fit[i] = fitness_rows(ta, row1, row2, n1, n2, td, p)
            if fit[i] > pbest_f[i]:
                pbest_f[i] = fit[i]
                pbest[i] = p
                if fit[i] > gbest_f:
                    gbest_f = fit[i]
                    gbest = p
        if hist_gbest.shape[0] > t:
            hist_gbest[t] = gbest
            hist_fit[t] = gbest_f
    return gbest, gbest_f


@numba.njit(cache=True)
def table_lookup(sa, ta, tab, n_axis, t_axis, alpha_tab, n1, n2, td, lo, hi):  # pragma: no cover
    """Alpha from a precomputed optimal table: the four neighbouring cells' alphas are the
    candidates (clipped to [lo, hi]); the one with the best fitness here wins."""
    dn = n_axis[1] - n_axis[0]
    dt = t_axis[1] - t_axis[0]
    fi = (n1 - n_axis[0]) / dn
    fj = (td - t_axis[0]) / dt
    i0 = min(max(int(np.floor(fi)), 0), n_axis.shape[0] - 2)
    j0 = min(max(int(np.floor(fj)), 0), t_axis.shape[0] - 2)
    best_a = lo
    best_f = -1.0
    for di in range(2):
        for dj in range(2):
            a = alpha_tab[i0 + di, j0 + dj]
            if a < lo:
                a = lo
            elif a > hi:
                a = hi
            f = fitness(sa, ta, tab, n1, n2, td, a)
            if f > best_f:
                best_f = f
                best_a = a
    return best_a, best_f


@numba.njit(cache=True)
def build_table(sa, ta, tab, n_axis, t_axis, t_max_of_n, alpha_max, step):  # pragma: no cover
    """Optimal alpha (exhaustive, ``step``) at every (speed, demanded torque) grid point,
    within eq. 14 given the per-motor drive limit ``t_max_of_n`` at each speed."""
    out = np.zeros((n_axis.shape[0], t_axis.shape[0]))
    for i in range(n_axis.shape[0]):
        tmax = t_max_of_n[i]
        for j in range(t_axis.shape[0]):
            td = t_axis[j]
            if td <= 0.0:
                continue
            td_eff = min(td, 2.0 * tmax)
            if td_eff <= 0.0:  # no torque at this speed (at or above the maximum): alpha 0
                continue
            lo = max(0.0, 1.0 - tmax / td_eff)
            hi = min(alpha_max, tmax / td_eff)
            if hi < lo:
                hi = lo
            a, _ = exhaustive(sa, ta, tab, n_axis[i], n_axis[i], td_eff, lo, hi, step)
            out[i, j] = a
    return out
