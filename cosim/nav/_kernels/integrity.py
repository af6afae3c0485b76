"""The integrity monitor kernels of ``cosim.nav.integrity`` (the paper's eq. (4)–(5), (7)–(15)).

``monitor_step`` is one epoch of the monitor for every run (its state: the last fix and the
coast maxima, columns below), with the coasting protection level of eq. (5)
(``coast_protection_level``); ``moment_recursion`` the exact moment recursion of the analytic
model's coast table (``integrity.coast_error_table``). Each run's arithmetic is scalar and alone,
so run i is bit-identical whatever the batch.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

# columns of the monitor state (R, N_STATE), per run: the last fix (time, ekf bias rate ρ·√λmax,
# PL, σ and navigator variance of each axis) and the coast maxima of σ and |b| of each axis
T_FIX, BU, PL, SIGMA, P_FIX, MAX_SIGMA, MAX_BIAS = 0, 1, 2, 4, 6, 8, 10
N_STATE = 12


@numba.njit(cache=True)
def moment_recursion(phi, qd, mean, cov, n):  # noqa: ANN001, ANN202
    """``(|m_h|, P_hh)`` of ``m ← Φ m``, ``P ← (Φ P) Φᵀ + Q_d`` for n steps (3-state chain)."""
    bias, var = np.empty(n), np.empty(n)
    m, P, FP = mean.copy(), cov.copy(), np.empty((3, 3))
    for k in range(n):
        bias[k], var[k] = abs(m[2]), P[2, 2]
        m = phi @ m
        for i in range(3):
            for j in range(3):
                FP[i, j] = phi[i, 0] * P[0, j] + phi[i, 1] * P[1, j] + phi[i, 2] * P[2, j]
        for i in range(3):
            for j in range(3):
                P[i, j] = (
                    FP[i, 0] * phi[j, 0] + FP[i, 1] * phi[j, 1] + FP[i, 2] * phi[j, 2] + qd[i, j]
                )
    return bias, var


@numba.njit(cache=True)
def coast_protection_level(
    max_bias_m: Array,
    max_sigma_m: Array,
    pl_fix_m: Array,
    sigma_fix_m: Array,
    k_ffmd: float,
    k_md: float,
) -> Array:
    """eq. (5) with the last fix's H1 bound carried through the coast (module docstring).

    Scalars or arrays of one shape: the maxima of |b| and σ over the coast so far [m], the PL and
    σ of the last fix [m].
    """
    h1 = pl_fix_m + k_md * (max_sigma_m - sigma_fix_m)
    return max_bias_m + np.maximum(k_ffmd * max_sigma_m, h1)  # eq. (5)


@numba.njit(cache=True, inline="always")
def _max(a: float, b: float) -> float:
    """``np.maximum`` of two scalars (NaN if either is NaN)."""
    return a if (a >= b or a != a) else b


@numba.njit(cache=True)
def _lambda_max_sym3(P: Array, i: int, o: int) -> float:
    """λmax of the symmetric part of the 3 × 3 block ``P[i, o:o+3, o:o+3]`` (Smith 1961, closed
    form: the trigonometric solution of the characteristic cubic)."""
    a00, a11, a22 = P[i, o, o], P[i, o + 1, o + 1], P[i, o + 2, o + 2]
    a01 = 0.5 * (P[i, o, o + 1] + P[i, o + 1, o])
    a02 = 0.5 * (P[i, o, o + 2] + P[i, o + 2, o])
    a12 = 0.5 * (P[i, o + 1, o + 2] + P[i, o + 2, o + 1])
    off = a01 * a01 + a02 * a02 + a12 * a12
    if off == 0.0:
        return max(a00, a11, a22)
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    s = math.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * off) / 6.0)
    det = (
        b00 * (b11 * b22 - a12 * a12)
        - a01 * (a01 * b22 - a12 * a02)
        + a02 * (a01 * a12 - b11 * a02)
    )
    c = min(1.0, max(-1.0, det / (2.0 * s * s * s)))
    return q + 2.0 * s * math.cos(math.acos(c) / 3.0)


@numba.njit(cache=True)
def _interp_right_inf(x: float, xp: Array, fp: Array) -> float:
    """``np.interp(x, xp, fp, right=inf)`` for one x >= xp[0], the same arithmetic as numpy's."""
    n = xp.size
    if x > xp[n - 1]:
        return math.inf
    if x == xp[n - 1]:
        return fp[n - 1]
    lo, hi = 0, n - 1  # xp[lo] <= x < xp[hi]
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if xp[mid] <= x:
            lo = mid
        else:
            hi = mid
    if xp[lo] == x:
        return fp[lo]
    slope = (fp[lo + 1] - fp[lo]) / (xp[lo + 1] - xp[lo])
    return slope * (x - xp[lo]) + fp[lo]


@numba.njit(cache=True)
def monitor_step(
    t_s,
    fix,
    g_vpl,
    g_lpl,
    g_sv,
    g_sl,
    P,
    val,
    lal,
    state,
    u0,
    u1,
    k_ffmd,
    k_md,
    ba_prior_var,
    analytic,
    tab_t,
    tab_bias,
    tab_var,
):  # noqa: ANN001, ANN202
    """One epoch of every run (module docstring, eq. 4–5): update the state (R, N_STATE) in
    place; return vpl, lpl (R,) [m], their alerts, coasting (R,) and the coast time (R,) [s]."""
    n_runs = P.shape[0]
    vpl, lpl, coast_s = np.empty(n_runs), np.empty(n_runs), np.empty(n_runs)
    vpl_alert, lpl_alert, coasting = (
        np.empty(n_runs, np.bool_),
        np.empty(n_runs, np.bool_),
        np.empty(n_runs, np.bool_),
    )
    p, pl_fix, sigma_fix, pl = np.empty(2), np.empty(2), np.empty(2), np.empty(2)
    for i in range(n_runs):
        f = fix[min(i, fix.size - 1)]
        st = state[i]
        p[0] = P[i, 2, 2]  # δp_D; the lateral uᵀ P u written out (u has no down part)
        p[1] = u0 * u0 * P[i, 0, 0] + 2.0 * u0 * u1 * P[i, 0, 1] + u1 * u1 * P[i, 1, 1]
        g_pl = (g_vpl[min(i, g_vpl.size - 1)], g_lpl[min(i, g_lpl.size - 1)])
        g_sigma = (g_sv[min(i, g_sv.size - 1)], g_sl[min(i, g_sl.size - 1)])
        for a in range(2):
            pl_fix[a] = _max(g_pl[a], k_ffmd * math.sqrt(p[a]))
            sigma_fix[a] = _max(g_sigma[a], math.sqrt(p[a]))
        if f:  # store the fix; restart the coast maxima (eq. 5's max over [0, T] includes it)
            lam = max(_lambda_max_sym3(P, i, 9), 0.0)  # λmax(P_ba): any direction
            rho = 1.0 if ba_prior_var < 0.0 else min(1.0, lam / ba_prior_var)
            st[T_FIX], st[BU] = t_s, rho * math.sqrt(lam)
            for a in range(2):
                st[PL + a], st[SIGMA + a], st[P_FIX + a] = pl_fix[a], sigma_fix[a], p[a]
                st[MAX_SIGMA + a], st[MAX_BIAS + a] = sigma_fix[a], 0.0
        dt = 0.0 if f else t_s - st[T_FIX]
        seeded = math.isfinite(dt)
        dtc = dt if seeded else 0.0
        if analytic:
            bias = _interp_right_inf(dtc, tab_t, tab_bias)
            var = _interp_right_inf(dtc, tab_t, tab_var)
        else:
            bias = 0.5 * (dtc * dtc) * st[BU]
        for a in range(2):
            if analytic:
                sigma = math.sqrt(st[SIGMA + a] * st[SIGMA + a] + var)
            else:
                sigma = math.sqrt(p[a] + _max(0.0, st[SIGMA + a] * st[SIGMA + a] - st[P_FIX + a]))
            if seeded and not f:
                st[MAX_SIGMA + a] = _max(st[MAX_SIGMA + a], sigma)
                st[MAX_BIAS + a] = _max(st[MAX_BIAS + a], bias)
            if not seeded:
                pl[a] = math.inf
            elif f:
                pl[a] = pl_fix[a]
            else:
                pl[a] = coast_protection_level(
                    st[MAX_BIAS + a], st[MAX_SIGMA + a], st[PL + a], st[SIGMA + a], k_ffmd, k_md
                )
        vpl[i], lpl[i], coasting[i], coast_s[i] = pl[0], pl[1], not f, dt
        vpl_alert[i] = not pl[0] <= val[min(i, val.size - 1)]
        lpl_alert[i] = not pl[1] <= lal[min(i, lal.size - 1)]
    return vpl, lpl, vpl_alert, lpl_alert, coasting, coast_s
