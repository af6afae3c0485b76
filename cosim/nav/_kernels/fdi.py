"""The parity-space FDI kernels of ``cosim.nav.fdi``, batched over runs.

``projectors`` forms ``Q = W − W H (HᵀWH)⁻¹ HᵀW`` per weight pattern (``fdi.parity_projector``);
``accumulate`` and ``push_chunk`` (in one call: ``accumulate_push``) keep the chunk sums and the
short window / baseline running sums sample by sample, so any block split gives the same test; ``parity_test`` is the GLT
detection ``D = dᵀ Q d`` against its χ² threshold; ``signal_variance`` the scale-factor and
misalignment variance of the signal change; ``steady_tests`` runs the chunks and tests of a
block in one call once the baseline is full. Each run is computed alone (batch invariance).
"""

from __future__ import annotations

import numba
import numpy as np

from cosim.nav._kernels.scalar import inverse3

NUMBA_DEPENDS = {"cosim.nav._kernels.scalar": "dc8bea94ca4fe140"}


@numba.njit(cache=True)
def projectors(H, W):  # noqa: ANN001, ANN202
    """Q (M, n, n) of :func:`parity_projector` for each row of W (M, n); H (n, 3)."""
    M, n = W.shape
    Q = np.empty((M, n, n))
    WH, G, A, inv = np.empty((n, 3)), np.empty((n, 3)), np.empty((3, 3)), np.empty((3, 3))
    for m in range(M):
        for i in range(n):
            for a in range(3):
                WH[i, a] = W[m, i] * H[i, a]
        for a in range(3):
            for b in range(3):
                acc = 0.0
                for i in range(n):
                    acc += H[i, a] * WH[i, b]
                A[a, b] = acc  # Hᵀ W H
        if not inverse3(A, inv):  # HᵀWH is positive definite with two or more IMUs
            inv[:] = np.nan
        for i in range(n):
            for a in range(3):
                G[i, a] = WH[i, 0] * inv[0, a] + WH[i, 1] * inv[1, a] + WH[i, 2] * inv[2, a]
        for i in range(n):
            for j in range(n):
                Q[m, i, j] = -(G[i, 0] * WH[j, 0] + G[i, 1] * WH[j, 1] + G[i, 2] * WH[j, 2])
            Q[m, i, i] += W[m, i]
    return Q


@numba.njit(cache=True)
def accumulate(dtheta, dv, part, t0, n_part, n_c):  # noqa: ANN001, ANN202
    """Add samples ``t0 …`` of (R, K, T, 3) increments to the chunk sum ``part (R, 2, 3K)`` (in
    place, one sample after the other) until it holds ``n_c``; return (next t, samples in it)."""
    n_runs, K, T = dtheta.shape[0], dtheta.shape[1], dtheta.shape[2]
    take = min(n_c - n_part, T - t0)
    acc = np.empty(6)  # the six running sums of (r, k), kept in registers, in sample order
    for r in range(n_runs):
        for k in range(K):
            for i in range(3):
                acc[i], acc[3 + i] = part[r, 0, 3 * k + i], part[r, 1, 3 * k + i]
            for t in range(t0, t0 + take):
                for i in range(3):
                    acc[i] += dtheta[r, k, t, i]
                    acc[3 + i] += dv[r, k, t, i]
            for i in range(3):
                part[r, 0, 3 * k + i], part[r, 1, 3 * k + i] = acc[i], acc[3 + i]
    return t0 + take, n_part + take


@numba.njit(cache=True)
def push_chunk(ring, short, base, chunk, j, n_short):  # noqa: ANN001, ANN202
    """Chunk j enters the short window, chunk j - n_short moves to the baseline and chunk
    j - n_ring leaves it (running sums (R, 2, 3K), in place); the chunk sum is then reset to 0.
    """
    n_ring = ring.shape[0]
    ring2, short1, base1 = ring.reshape(n_ring, -1), short.reshape(-1), base.reshape(-1)
    chunk1 = chunk.reshape(-1)
    if j >= n_short:
        moving = ring2[(j - n_short) % n_ring]
        for i in range(chunk1.size):
            short1[i] -= moving[i]
            base1[i] += moving[i]
    if j >= n_ring:
        leaving = ring2[j % n_ring]
        for i in range(chunk1.size):
            base1[i] -= leaving[i]
    slot = ring2[j % n_ring]
    for i in range(chunk1.size):
        slot[i] = chunk1[i]
        short1[i] += chunk1[i]
        chunk1[i] = 0.0


@numba.njit(cache=True)
def accumulate_push(dtheta, dv, part, t0, n_part, n_c, ring, short, base, j, n_short):  # noqa: ANN001, ANN202
    """:func:`accumulate`, then :func:`push_chunk` (as chunk ``j``) once the chunk sum holds
    ``n_c`` samples; returns (next t, samples in the chunk sum, whether it was pushed)."""
    t1, n = accumulate(dtheta, dv, part, t0, n_part, n_c)
    if n < n_c:
        return t1, n, False
    push_chunk(ring, short, base, part, j, n_short)
    return t1, 0, True


@numba.njit(cache=True)
def parity_test(Q, which, d, thresholds, t_s, detect_time_s):  # noqa: ANN001, ANN202
    """y = Q d and the test ratios D / T with D = dᵀ Q d (GLT detection, pᵀ(VΣVᵀ)⁻¹p).

    Q (P, 2, n, n) per pattern, which (R,) pattern of each run, d (R, 2, n), thresholds (R, 1).
    Returns y (R, 2, n), ratio (R, 2), its maximum (R,) and the alarm (R,); the first alarm's
    time ``t_s`` goes to ``detect_time_s (R,)`` (in place).
    """
    n_runs, S, n = d.shape
    y = np.empty_like(d)
    ratio, top, alarm = np.empty((n_runs, S)), np.empty(n_runs), np.zeros(n_runs, np.bool_)
    for r in range(n_runs):
        q = which[r]
        for c in range(S):
            D = 0.0
            for i in range(n):
                acc = 0.0
                for j in range(n):
                    acc += Q[q, c, i, j] * d[r, c, j]
                y[r, c, i] = acc
                D += d[r, c, i] * acc
            ratio[r, c] = D / thresholds[r, 0]
            top[r] = ratio[r, c] if c == 0 or ratio[r, c] > top[r] else top[r]
            alarm[r] |= ratio[r, c] > 1.0
        if alarm[r] and np.isnan(detect_time_s[r]):
            detect_time_s[r] = t_s
    return y, ratio, top, alarm


@numba.njit(cache=True)
def signal_variance(include, C_sb, d_rate, sf2, mis2):  # noqa: ANN001, ANN202
    """(R, 2, 3K) variance of d from scale factor and misalignment on the signal change.

    include (R, K), C_sb (K, 3, 3), d_rate (R, 2, 3K) mean-rate differences, sf2 / mis2 (2,)
    the squared scale-factor and misalignment stds of gyro and accel. The signal change is the
    fused (trusted-IMU average) d rotated into each sensor frame.
    """
    n_runs, S, n = d_rate.shape
    K = n // 3
    out = np.empty((n_runs, S, n))
    ds_b, ds = np.empty(3), np.empty(3)
    for r in range(n_runs):
        n_inc = 0
        for k in range(K):
            n_inc += include[r, k]
        for c in range(S):
            for i in range(3):  # mean over trusted IMUs of C_bs d_s
                acc = 0.0
                for k in range(K):
                    if include[r, k]:
                        for j in range(3):
                            acc += C_sb[k, j, i] * d_rate[r, c, 3 * k + j]
                ds_b[i] = acc / n_inc
            for k in range(K):
                for i in range(3):
                    ds[i] = (
                        C_sb[k, i, 0] * ds_b[0] + C_sb[k, i, 1] * ds_b[1] + C_sb[k, i, 2] * ds_b[2]
                    )
                total = ds[0] * ds[0] + ds[1] * ds[1] + ds[2] * ds[2]
                for i in range(3):
                    out[r, c, 3 * k + i] = sf2[c] * (ds[i] * ds[i]) + mis2[c] * (
                        total - ds[i] * ds[i]
                    )
    return out


@numba.njit(cache=True)
def steady_tests(
    dtheta,
    dv,
    part,
    t0,
    n_part,
    n_c,
    ring,
    short,
    base,
    j,
    n_short,
    n_base,
    dur_s,
    Q,
    which,
    thresholds,
    t_s,
    detect_time_s,
    alarm,
    stat,
    y_out,
    ratio_out,
):  # noqa: ANN001, ANN202
    """:func:`accumulate_push` and the test of each completed chunk over samples ``t0 …`` of a
    block, once the baseline is full (``n_base`` chunks: ``Q`` no longer changes): ``d`` the
    short-window mean rate less the baseline's, :func:`parity_test` against ``thresholds``,
    ``alarm |= top > 1`` and ``stat = fmax(stat, top)`` (R,) in place, as ``ParityFdi.step``.
    Stops after the first test that alarms in any run (its isolation is Python's).

    Returns (next t, samples in the chunk sum, chunks pushed, whether a test alarmed); the
    alarming test's ``y (R, 2, n)`` and ``ratio (R, 2)`` of :func:`parity_test` go to ``y_out``,
    ``ratio_out`` (no arrays returned: numba boxes each, about 0.8 µs a call).
    """
    T = dtheta.shape[2]
    d = np.empty_like(short)
    i, pushed_n = t0, 0
    while i < T:
        i, n_part, pushed = accumulate_push(
            dtheta, dv, part, i, n_part, n_c, ring, short, base, j + pushed_n, n_short
        )
        if not pushed:
            break
        pushed_n += 1
        ws, wb = n_short * dur_s, n_base * dur_s
        d1, s1, b1 = d.reshape(-1), short.reshape(-1), base.reshape(-1)
        for m in range(d1.size):
            d1[m] = s1[m] / ws - b1[m] / wb
        y, ratio, top, hit = parity_test(Q, which, d, thresholds, t_s[i - 1], detect_time_s)
        for r in range(top.size):
            alarm[r] |= top[r] > 1.0
            if not np.isnan(top[r]) and (np.isnan(stat[r]) or top[r] > stat[r]):
                stat[r] = top[r]
        if hit.any():
            y_out[...] = y
            ratio_out[...] = ratio
            return i, n_part, pushed_n, True
    return i, n_part, pushed_n, False
