"""The navigator's time update in one call per covariance epoch (numba), behind
``Navigator.propagate``: the numpy glue around the strapdown and the covariance kernels moved in.

``strapdown_segment`` removes the held bias estimates from ``n`` raw increments and integrates
them (``strapdown.mechanize_in_place``); ``covariance_epoch`` forms the mid-interval state, runs
``ekf.propagate_covariance_kernel`` and starts the next interval (the bias and fix-error
estimates' decay, the specific-force sum reset, the start state kept); ``segment_and_epoch`` is
the two in one call, the segment that ends an interval. The arithmetic is the numpy code's,
element by element in the same order (the quaternion norm's sum of squares left to right, as
``np.linalg.norm`` adds four terms), so the navigator's output is bit-identical; the readable
equations are ``cosim.nav.strapdown`` and ``cosim.nav.ekf`` (Groves 2nd ed. ch. 5, 14).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from cosim.nav._kernels.ekf import propagate_covariance_kernel
from cosim.nav._kernels.strapdown import mechanize_in_place

NUMBA_DEPENDS = {
    "cosim.nav._kernels.ekf": "917ee83a70119e6e",
    "cosim.nav._kernels.strapdown": "b5072169e3fce007",
}


@numba.njit(cache=True)
def strapdown_segment(lat, lon, h, v, q, dth, dv, k0, n, b_g, b_a, dt, dth_prev, dv_prev, f_n_sum):  # noqa: ANN001, ANN201
    """``mechanize_in_place`` over samples ``k0 … k0 + n − 1`` of the raw increments ``dth, dv
    (R, T, 3)`` [rad, m/s] less the bias estimates ``b_g, b_a (R, 3)`` held over the segment
    (``dθ − b_g Δt``, ``Δv − b_a Δt``); the state arrays are updated in place."""
    n_runs = dth.shape[0]
    th, u = np.empty((n_runs, n, 3)), np.empty((n_runs, n, 3))
    for r in range(n_runs):
        for i in range(n):
            for c in range(3):
                th[r, i, c] = dth[r, k0 + i, c] - b_g[r, c] * dt
                u[r, i, c] = dv[r, k0 + i, c] - b_a[r, c] * dt
    mechanize_in_place(lat, lon, h, v, q, th, u, dth_prev, dv_prev, dt, f_n_sum)


@numba.njit(cache=True)
def covariance_epoch(
    P,
    lat,
    lon,
    h,
    v,
    q,
    start_lat,
    start_h,
    start_v,
    start_q,
    f_n_sum,
    f_lp,
    alpha,
    dt,
    tau_a,
    tau_g,
    qc,
    phi_f,
    C_fix,
    ia,
    ig,
    e,
    gm_a,
    gm_g,
    phi_a,
    phi_g,
):  # noqa: ANN001, ANN201
    """One covariance epoch over ``dt`` [s]: ``propagate_covariance_kernel`` at the mid-interval
    state (the mean of the start state ``start_* `` and the current one, the quaternion mean
    normalised), then, unless it reports a divergence, ``e *= phi_f`` (the fix-error estimate),
    ``gm_a *= phi_a``, ``gm_g *= phi_g`` (the Gauss–Markov bias estimates follow their mean,
    ``b̂' = e^(−Δt/τ) b̂``, paper eq. (2); ``(R, 3)``), ``f_n_sum = 0`` and the start state set to
    the current one. Returns the kernel's ``(run, state)``."""
    n_runs = lat.shape[0]
    lat_mid, h_mid = np.empty(n_runs), np.empty(n_runs)
    v_mid, q_mid = np.empty((n_runs, 3)), np.empty((n_runs, 4))
    for r in range(n_runs):
        lat_mid[r] = 0.5 * (start_lat[r] + lat[r])
        h_mid[r] = 0.5 * (start_h[r] + h[r])
        for c in range(3):
            v_mid[r, c] = 0.5 * (start_v[r, c] + v[r, c])
        s = 0.0
        for c in range(4):
            q_mid[r, c] = q[r, c] + start_q[r, c]
            s = q_mid[r, c] * q_mid[r, c] if c == 0 else s + q_mid[r, c] * q_mid[r, c]
        norm = math.sqrt(s)
        for c in range(4):
            q_mid[r, c] /= norm
    bad = propagate_covariance_kernel(
        P, lat_mid, lon, h_mid, v_mid, q_mid, f_n_sum, f_lp, alpha, dt, tau_a, tau_g, qc, phi_f,
        C_fix, ia, ig,
    )  # fmt: skip
    if bad[0] >= 0:
        return bad
    for r in range(n_runs):
        start_lat[r], start_h[r] = lat[r], h[r]
        for c in range(3):
            e[r, c] *= phi_f
            gm_a[r, c] *= phi_a[r, c]
            gm_g[r, c] *= phi_g[r, c]
            f_n_sum[r, c] = 0.0
            start_v[r, c] = v[r, c]
        for c in range(4):
            start_q[r, c] = q[r, c]
    return bad


@numba.njit(cache=True)
def segment_and_epoch(
    dth, dv, k0, n, b_g, b_a, dt_imu, dth_prev, dv_prev, P, lat, lon, h, v, q, *epoch
):  # noqa: ANN001, ANN201
    """``strapdown_segment`` of the segment that completes a covariance interval, then its
    ``covariance_epoch``, in one call (the navigator's common step); arguments as theirs, the
    segment's first, ``epoch`` the rest of ``covariance_epoch``'s after ``q``."""
    f_n_sum = epoch[4]
    strapdown_segment(
        lat, lon, h, v, q, dth, dv, k0, n, b_g, b_a, dt_imu, dth_prev, dv_prev, f_n_sum
    )
    return covariance_epoch(P, lat, lon, h, v, q, *epoch)
