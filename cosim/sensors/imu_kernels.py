"""The IMU array's error kernels (numba), behind ``cosim.sensors.imu``: paper eq. (1)–(2) on a
block of samples of every run and IMU (:func:`error_kernel`), then saturation, quantisation and
stuck outputs (:func:`output_kernel`). The model, the draw order and the units are the
``cosim.sensors.imu`` module docstring's; each stream is numpy's PCG64 and ziggurat bit for bit
(``cosim.sensors.pcg``), eight runs' streams drawn at once in vector lanes.
"""

from __future__ import annotations

import numba
import numpy as np

from cosim import lanes
from cosim.lanes import LANES, MIN_RUNS
from cosim.sensors.pcg import (
    draw_lanes,
    finish_normal,
    ki_double,
    next_normal,
    wi_double,
)

# next_normal, draw_lanes and the lane operations compile into the kernels
NUMBA_DEPENDS = {
    "cosim.lanes": "a05bf307539899f6",
    "cosim.sensors.pcg": "9b3bf2116d09ce4b",
}

NORMALS_PER_SAMPLE = 12  # white gyro xyz, white accel xyz, GM drive gyro xyz, GM drive accel xyz


# --- the error kernel --------------------------------------------------------------------------


@numba.njit(cache=True)
def error_kernel(pcg, gm, A, b0, phi, gm_drive, white_sd, true_s, dt, out):  # noqa: ANN001
    """eq. (1)–(2) on one block: every run r, IMU k, sample t, channel c (gyro xyz, accel xyz).

    pcg (R,K,4) uint64, gm (R,K,6) GM state [u] (updated), A (R,K,2,3,3) (I+M)(1+s_f),
    b0 (R,K,6) [u], phi/gm_drive/white_sd (6,), true_s (K,T,6) true increments in sensor frames,
    out (2,R,K,T,3) increments of gyro and accel. Eight runs' streams draw at once in vector
    lanes (:func:`_errors_lanes`), a block of fewer than ``MIN_RUNS`` runs one run at a time
    (:func:`_errors_run`): each run's normals and arithmetic are the same either way.
    """
    n_runs, K = pcg.shape[0], pcg.shape[1]
    w = LANES
    T = true_s.shape[1]
    scratch = (
        np.empty(NORMALS_PER_SAMPLE * w),
        np.empty(30 * w),
        np.zeros(4 * w, np.uint64),
        np.empty(2 * T * 3 * w),
    )
    for r0 in range(0, n_runs, w):
        block = min(w, n_runs - r0)
        for k in range(K):
            if block < MIN_RUNS:
                for r in range(r0, r0 + block):
                    _errors_run(r, k, pcg, gm, A, b0, phi, gm_drive, white_sd, true_s, dt, out)
            else:
                _errors_lanes(
                    r0, block, k, pcg, gm, A, b0, phi, gm_drive, white_sd, true_s, dt, out, *scratch
                )


@numba.njit(cache=True)
def _errors_run(r, k, pcg, gm, A, b0, phi, gm_drive, white_sd, true_s, dt, out):  # noqa: ANN001
    """:func:`error_kernel` for run ``r``, IMU ``k``."""
    z = np.empty(NORMALS_PER_SAMPLE)
    g = gm[r, k].copy()  # GM state, kept local so that it stays in cache and registers
    bias_dt = b0[r, k] * dt
    a = A[r, k]
    hi, lo, inc_hi, inc_lo = pcg[r, k, 0], pcg[r, k, 1], pcg[r, k, 2], pcg[r, k, 3]
    for t in range(true_s.shape[1]):
        for c in range(NORMALS_PER_SAMPLE):
            z[c], hi, lo = next_normal(hi, lo, inc_hi, inc_lo)
        for s in range(2):
            x0, x1, x2 = true_s[k, t, 3 * s], true_s[k, t, 3 * s + 1], true_s[k, t, 3 * s + 2]
            for i in range(3):
                c = 3 * s + i
                y = a[s, i, 0] * x0 + a[s, i, 1] * x1 + a[s, i, 2] * x2  # eq. (1)
                out[s, r, k, t, i] = y + bias_dt[c] + g[c] * dt + white_sd[c] * z[c]
                g[c] = phi[c] * g[c] + gm_drive[c] * z[6 + c]  # eq. (2)
    gm[r, k] = g
    pcg[r, k, 0], pcg[r, k, 1] = hi, lo


@numba.njit(cache=True)
def _errors_lanes(
    r0, block, k, pcg, gm, A, b0, phi, gm_drive, white_sd, true_s, dt, out, z, own, st, made
):  # noqa: ANN001
    """:func:`_errors_run` for runs ``r0 … r0 + block − 1`` (a lane past the last repeats it,
    unused) in vector lanes: their streams draw together (``pcg.draw_lanes``; a lane whose draw
    the ziggurat's first test rejects is finished alone, ``pcg.finish_normal``) and each run's
    eq. (1)–(2) run on its lane. ``z``, ``own (30 · LANES)`` (the runs' ``A``, ``b0 Δt``, GM
    state), ``st (4 · LANES)`` (their streams) and ``made (2 · T · 3 · LANES)`` (their output,
    moved into ``out`` by transposes at the end) are scratch in the lane layout."""
    w, n_runs, T, all_lanes = LANES, pcg.shape[0], true_s.shape[1], (1 << LANES) - 1
    for lane in range(w):
        r = min(r0 + lane, n_runs - 1)
        for j in range(18):
            own[j * w + lane] = A[r, k, j // 9, (j // 3) % 3, j % 3]
        for c in range(6):
            own[(18 + c) * w + lane] = b0[r, k, c] * dt
            own[(24 + c) * w + lane] = gm[r, k, c]
        for j in range(4):
            st[j * w + lane] = pcg[r, k, j]
    hi, lo = lanes.load(st, 0), lanes.load(st, w)
    inc_hi, inc_lo = lanes.load(st, 2 * w), lanes.load(st, 3 * w)
    ld = lanes.load
    for t in range(T):
        for c in range(NORMALS_PER_SAMPLE):
            hi, lo, r_draw, x, accepted = draw_lanes(hi, lo, inc_hi, inc_lo, ki_double, wi_double)
            if accepted != all_lanes:
                for lane in range(w):
                    if not (accepted >> lane) & 1:
                        xl, hl, ll = finish_normal(
                            lanes.element(r_draw, lane),
                            lanes.element(hi, lane),
                            lanes.element(lo, lane),
                            lanes.element(inc_hi, lane),
                            lanes.element(inc_lo, lane),
                        )
                        x = lanes.insert(x, lane, xl)
                        hi, lo = lanes.insert(hi, lane, hl), lanes.insert(lo, lane, ll)
            lanes.store(z, c * w, x)
        for s in range(2):
            x0, x1, x2 = true_s[k, t, 3 * s], true_s[k, t, 3 * s + 1], true_s[k, t, 3 * s + 2]
            for i in range(3):
                c, j = 3 * s + i, (9 * s + 3 * i) * w
                y = ld(own, j) * x0 + ld(own, j + w) * x1 + ld(own, j + 2 * w) * x2  # eq. (1)
                g = ld(own, (24 + c) * w)
                o = y + ld(own, (18 + c) * w) + g * dt + white_sd[c] * ld(z, c * w)
                lanes.store(made, ((s * T + t) * 3 + i) * w, o)
                g = phi[c] * g + gm_drive[c] * ld(z, (6 + c) * w)  # eq. (2)
                lanes.store(own, (24 + c) * w, g)
    for s in range(2):  # each run's samples out of the lanes: out[s, r, k] is its (T, 3)
        m, flat = 3 * T, out.reshape(-1)
        first = ((s * n_runs + r0) * out.shape[2] + k) * m  # out[s, r0, k, 0, 0]
        lanes.unpack_strided(
            made[s * m * w : (s + 1) * m * w], flat, first, out.shape[2] * m, block, m
        )
    lanes.store(st, 0, hi)
    lanes.store(st, w, lo)
    for lane in range(block):
        r = r0 + lane
        for c in range(6):
            gm[r, k, c] = own[(24 + c) * w + lane]
        pcg[r, k, 0], pcg[r, k, 1] = st[lane], st[w + lane]


@numba.njit(cache=True)
def output_kernel(out, sat_u_s, quantum, rem, stuck, last):  # noqa: ANN001
    """Saturation, quantisation with carried remainder, stuck outputs (in place).

    out (R,K,T,3), sat_u_s/quantum (3,), rem/last (R,K,3) state, stuck (K,T,3) bool.
    """
    n_runs, K, T = out.shape[0], out.shape[1], out.shape[2]
    for r in range(n_runs):
        for k in range(K):
            for t in range(T):
                for i in range(3):
                    if stuck[k, t, i]:
                        out[r, k, t, i] = last[r, k, i]
                        continue
                    y = min(max(out[r, k, t, i], -sat_u_s[i]), sat_u_s[i])
                    if quantum[i] > 0.0:
                        acc = y + rem[r, k, i]
                        y = quantum[i] * np.floor(acc / quantum[i] + 0.5)
                        rem[r, k, i] = acc - y
                    out[r, k, t, i] = y
                    last[r, k, i] = y
