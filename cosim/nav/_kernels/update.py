"""The error-state Kalman filter's measurement updates (numba), batched over runs.

``correct_position_kernel`` is ``cosim.nav.ekf.correct`` with the lever-arm position measurement
(Joseph form, χ² gate), ``correct_heading_kernel`` the same with a heading (yaw) measurement;
``first_not_positive_definite`` is the Cholesky test of the divergence guard. The position
update's Joseph form and its Cholesky test, the 18 × 18 products that dominate it, run for eight
runs at a time in vector lanes (``cosim.lanes``), the gate and the gain one run at a
time; each run is computed alone and in the same order whatever ``R`` (batch invariance), and
the tests check the kernels against the readable numpy functions of ``cosim.nav.ekf``.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from cosim import lanes
from cosim.lanes import LANES, MIN_RUNS
from cosim.nav._kernels.scalar import inverse3

NUMBA_DEPENDS = {
    "cosim.lanes": "a05bf307539899f6",
    "cosim.nav._kernels.scalar": "dc8bea94ca4fe140",
}


@numba.njit(cache=True)
def correct_position_kernel(P, nu, l_n, Rm, valid, gate, x, nis, accepted):
    """χ²-gated Joseph-form update with a lever-arm position fix, in place, for ``R`` runs.

    The measurement of :func:`correct` with ``z = −nu`` (estimate − fix) and
    ``H = [I₃, 0, −[l_n×], 0, 0, I₃]``, written out because the products dominate:
    ``S = H P Hᵀ + R``, ``K = P Hᵀ S⁻¹``, ``x = K z``,
    ``P = (I − K H) P (I − K H)ᵀ + K R Kᵀ`` (the tests check that both agree with ``cosim.nav.ekf.correct``).
    ``S``, the gate, ``K`` and ``x`` one run at a time; the Joseph form and the Cholesky test of
    the accepted runs for ``LANES`` runs at once (:func:`_joseph_lanes`, :func:`_cholesky_lanes`),
    each lane's sums in one run's order, or one run at a time in a block of fewer than
    ``MIN_RUNS`` runs (:func:`_joseph_run`, :func:`_cholesky_fails`), with the same results.

    Parameters (R runs): ``P (R, n, n)`` (the 18 states and any turn-on bias states after them,
    which ``H`` does not touch) updated where accepted; ``nu (R, 3)`` innovation fix −
    predicted fix, NED m; ``l_n (R, 3)`` lever arm in NED, m; ``Rm (R, 3, 3)`` white fix covariance;
    ``valid (R,)``; ``gate`` χ² threshold. Outputs: ``x (R, n)`` (zero where not accepted),
    ``nis (R,)`` (NaN without a fix), ``accepted (R,)``. Returns ``(run, state)`` of the first
    updated covariance whose Cholesky factorization fails, else ``(−1, −1)``.
    """
    n_runs, n, w = P.shape[0], P.shape[1], LANES
    P_flat = P.reshape(-1)  # run r's P at r·n² (P is contiguous)
    PHt, K, MHt = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    S, Si = np.zeros((3, 3)), np.zeros((3, 3))
    M, L = np.zeros((n, n)), np.zeros((n, n))  # one run's Joseph form and Cholesky scratch
    # the lanes' P, P Hᵀ, K, lever arm, R and the Joseph form's and Cholesky's scratch
    lanes_n = n if n_runs >= MIN_RUNS else 0
    P_l, M_l, L_l = (
        np.zeros(lanes_n * n * w),
        np.zeros(lanes_n * n * w),
        np.zeros(lanes_n * n * w),
    )
    PHt_l, K_l, MHt_l = (
        np.zeros(lanes_n * 3 * w),
        np.zeros(lanes_n * 3 * w),
        np.zeros(lanes_n * 3 * w),
    )
    l_l, R_l, pivot = np.zeros(3 * w), np.zeros(9 * w), np.zeros(w)
    fails = np.zeros(w, np.int64)
    bad_run, bad_state = -1, -1
    for r0 in range(0, n_runs, w):
        block = min(w, n_runs - r0)  # lanes past the last run, and rejected ones, are not used
        for lane in range(block):
            r = r0 + lane
            x[r, :] = 0.0
            accepted[r] = False
            nis[r] = np.nan
            if not valid[r]:
                continue
            _times_ht(P[r], l_n[r], PHt)  # P Hᵀ
            for j in range(3):  # S = H (P Hᵀ) + R: rows p, −[l×] ψ, e of P Hᵀ
                b0, b1, b2 = PHt[6, j], PHt[7, j], PHt[8, j]
                S[0, j] = PHt[0, j] - (l_n[r, 1] * b2 - l_n[r, 2] * b1) + PHt[15, j] + Rm[r, 0, j]
                S[1, j] = PHt[1, j] - (l_n[r, 2] * b0 - l_n[r, 0] * b2) + PHt[16, j] + Rm[r, 1, j]
                S[2, j] = PHt[2, j] - (l_n[r, 0] * b1 - l_n[r, 1] * b0) + PHt[17, j] + Rm[r, 2, j]
            if not inverse3(S, Si):
                continue
            z0, z1, z2 = -nu[r, 0], -nu[r, 1], -nu[r, 2]  # z = estimate − fix
            q = 0.0
            for i in range(3):
                q += (z0 * Si[0, i] + z1 * Si[1, i] + z2 * Si[2, i]) * (z0, z1, z2)[i]
            nis[r] = q  # νᵀ S⁻¹ ν
            if not q <= gate:
                continue
            accepted[r] = True
            for i in range(n):  # K = P Hᵀ S⁻¹, x = K z
                for j in range(3):
                    K[i, j] = PHt[i, 0] * Si[0, j] + PHt[i, 1] * Si[1, j] + PHt[i, 2] * Si[2, j]
                x[r, i] = K[i, 0] * z0 + K[i, 1] * z1 + K[i, 2] * z2
            if block < MIN_RUNS:  # too few runs for the lanes to pay (R = 1, a last block)
                _joseph_run(P[r], PHt, K, l_n[r], Rm[r], M, MHt)
                if bad_run < 0:
                    bad_state = _cholesky_fails(P[r], L)
                    if bad_state >= 0:
                        bad_run = r
                continue
            for i in range(n):  # P Hᵀ and K into the lanes (P after the block's loop)
                for j in range(3):
                    K_l[(i * 3 + j) * w + lane] = K[i, j]
                    PHt_l[(i * 3 + j) * w + lane] = PHt[i, j]
            for j in range(3):
                l_l[j * w + lane] = l_n[r, j]
                for a in range(3):
                    R_l[(a * 3 + j) * w + lane] = Rm[r, a, j]
        n_accepted = accepted[r0 : r0 + block].sum()
        if block < MIN_RUNS or n_accepted == 0:
            continue
        lanes.pack(P_flat, r0, block, n * n, P_l)  # a rejected lane's result is not used
        _joseph_lanes(P_l, PHt_l, K_l, l_l, R_l, M_l, MHt_l, n)
        if bad_run < 0:
            _cholesky_lanes(P_l, L_l, pivot, n, fails)
        if n_accepted == block:
            lanes.unpack(P_l, P_flat, r0, block, n * n)
        for lane in range(block):
            r = r0 + lane
            if not accepted[r]:
                continue
            if n_accepted < block:
                for i in range(n):
                    for k in range(n):
                        P[r, i, k] = P_l[(i * n + k) * w + lane]
            if bad_run < 0 and fails[lane] >= 0:
                bad_run, bad_state = r, fails[lane]
    return bad_run, (bad_state if bad_run >= 0 else -1)


@numba.njit(cache=True)
def _joseph_lanes(P, PHt, K, l, Rm, M, MHt, n):
    """``P = (I − K H) P (I − K H)ᵀ + K R Kᵀ`` in place for the lanes' runs, as
    ``M = P − K (P Hᵀ)ᵀ`` and ``P = M − (M Hᵀ) Kᵀ + K R Kᵀ`` (symmetric by construction); lane
    layout, flat: ``P, M (n, n)``, ``PHt, K, MHt (n, 3)``, ``l (3,)``, ``Rm (3, 3)``."""
    ld, w = lanes.load, LANES
    for i in range(n):
        k0, k1, k2 = ld(K, (i * 3) * w), ld(K, (i * 3 + 1) * w), ld(K, (i * 3 + 2) * w)
        for k in range(n):
            s = lanes.add(
                lanes.add(
                    lanes.mul(k0, ld(PHt, (k * 3) * w)), lanes.mul(k1, ld(PHt, (k * 3 + 1) * w))
                ),
                lanes.mul(k2, ld(PHt, (k * 3 + 2) * w)),
            )
            lanes.store(M, (i * n + k) * w, lanes.sub(ld(P, (i * n + k) * w), s))
    l0, l1, l2 = ld(l, 0), ld(l, w), ld(l, 2 * w)
    d = np.empty(3 * w)  # (K R − M Hᵀ)[i, j] of a row i, j = 0, 1, 2
    for i in range(n):  # M Hᵀ, as _times_ht
        a0, a1, a2 = ld(M, (i * n + 6) * w), ld(M, (i * n + 7) * w), ld(M, (i * n + 8) * w)
        p0, p1, p2 = ld(M, (i * n) * w), ld(M, (i * n + 1) * w), ld(M, (i * n + 2) * w)
        e0, e1, e2 = ld(M, (i * n + 15) * w), ld(M, (i * n + 16) * w), ld(M, (i * n + 17) * w)
        m0 = lanes.add(lanes.sub(lanes.add(p0, lanes.mul(a1, l2)), lanes.mul(a2, l1)), e0)
        m1 = lanes.add(lanes.add(lanes.sub(p1, lanes.mul(a0, l2)), lanes.mul(a2, l0)), e1)
        m2 = lanes.add(lanes.sub(lanes.add(p2, lanes.mul(a0, l1)), lanes.mul(a1, l0)), e2)
        lanes.store(MHt, (i * 3) * w, m0)
        lanes.store(MHt, (i * 3 + 1) * w, m1)
        lanes.store(MHt, (i * 3 + 2) * w, m2)
    for i in range(n):
        k0, k1, k2 = ld(K, (i * 3) * w), ld(K, (i * 3 + 1) * w), ld(K, (i * 3 + 2) * w)
        for j in range(3):
            kr = lanes.add(
                lanes.add(lanes.mul(k0, ld(Rm, j * w)), lanes.mul(k1, ld(Rm, (3 + j) * w))),
                lanes.mul(k2, ld(Rm, (6 + j) * w)),
            )
            lanes.store(d, j * w, lanes.sub(kr, ld(MHt, (i * 3 + j) * w)))
        d0, d1, d2 = ld(d, 0), ld(d, w), ld(d, 2 * w)
        for k in range(i, n):
            s = lanes.add(ld(M, (i * n + k) * w), lanes.mul(d0, ld(K, (k * 3) * w)))
            s = lanes.add(s, lanes.mul(d1, ld(K, (k * 3 + 1) * w)))
            s = lanes.add(s, lanes.mul(d2, ld(K, (k * 3 + 2) * w)))
            lanes.store(P, (i * n + k) * w, s)
            lanes.store(P, (k * n + i) * w, s)


@numba.njit(cache=True)
def _cholesky_lanes(P, L, pivot, n, fails):
    """:func:`_cholesky_fails` for the lanes' runs (lane layout, flat ``P, L (n, n)``):
    ``fails[lane]`` the pivot at which that lane's factorization fails (NaN too), else −1.
    A lane goes on past its failure with values that are no longer used."""
    ld, w = lanes.load, LANES
    fails[:] = -1
    for j in range(n):
        d = ld(P, (j * n + j) * w)
        for k in range(j):
            ljk = ld(L, (j * n + k) * w)
            d = lanes.sub(d, lanes.mul(ljk, ljk))
        lanes.store(pivot, 0, d)
        for lane in range(w):
            if fails[lane] < 0 and not pivot[lane] > 0.0:
                fails[lane] = j
        ljj = lanes.sqrt(d)
        lanes.store(L, (j * n + j) * w, ljj)
        for i in range(j + 1, n):
            t = ld(P, (i * n + j) * w)
            for k in range(j):
                t = lanes.sub(t, lanes.mul(ld(L, (i * n + k) * w), ld(L, (j * n + k) * w)))
            lanes.store(L, (i * n + j) * w, lanes.div(t, ljj))


@numba.njit(cache=True)
def correct_heading_kernel(P, q, hdg, r_var, gate, x, nu, nis, accepted):
    """χ²-gated Joseph-form update with a heading (yaw) measurement, in place, for ``R`` runs.

    ``z = yaw(q̂) − hdg`` (wrapped to ±π) ``= H x + v``, ``H`` nonzero on ψ only
    (``cosim.nav.ekf.heading_row``), ``var v = r_var``; ``S = H P Hᵀ + r``, ``K = P Hᵀ / S``,
    ``P = P − (P Hᵀ)(P Hᵀ)ᵀ / S`` (the Joseph form ``(I − K H) P (I − K H)ᵀ + K r Kᵀ`` at the
    optimal gain, written symmetric).
    ``hdg`` NaN: no measurement for that run. Outputs ``x (R, n)`` (zero where not accepted),
    ``nu (R,)`` the innovation ``hdg − yaw(q̂)`` (NaN without a measurement), ``nis (R,)``,
    ``accepted (R,)``. Returns ``(run, state)`` of the first updated covariance whose Cholesky
    factorization fails, else ``(−1, −1)``.
    """
    n = P.shape[1]
    PHt = np.zeros(n)
    L = np.zeros((n, n))
    bad_run, bad_state = -1, -1
    for r in range(P.shape[0]):
        x[r, :] = 0.0
        accepted[r] = False
        nis[r] = np.nan
        nu[r] = np.nan
        if not math.isfinite(hdg[r]):
            continue
        q0, q1, q2, q3 = q[r, 0], q[r, 1], q[r, 2], q[r, 3]
        c00 = q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3
        c10 = 2.0 * (q1 * q2 + q0 * q3)
        c20 = 2.0 * (q1 * q3 - q0 * q2)
        d = c00 * c00 + c10 * c10
        h0, h1, h2 = -c20 * c00 / d, -c20 * c10 / d, 1.0
        yaw = math.atan2(c10, c00)
        z = yaw - hdg[r]
        z = math.atan2(math.sin(z), math.cos(z))  # wrapped to ±π
        nu[r] = -z
        for i in range(n):
            PHt[i] = P[r, i, 6] * h0 + P[r, i, 7] * h1 + P[r, i, 8] * h2
        S = PHt[6] * h0 + PHt[7] * h1 + PHt[8] * h2 + r_var
        if not S > 0.0:
            continue
        nis[r] = z * z / S
        if not nis[r] <= gate:
            continue
        accepted[r] = True
        for i in range(n):
            x[r, i] = PHt[i] / S * z
        for i in range(n):
            for k in range(i, n):
                v = P[r, i, k] - PHt[i] * PHt[k] / S
                P[r, i, k] = v
                P[r, k, i] = v
        if bad_run < 0:
            bad_state = _cholesky_fails(P[r], L)
            if bad_state >= 0:
                bad_run = r
    return bad_run, (bad_state if bad_run >= 0 else -1)


@numba.njit(cache=True)
def _joseph_run(P, PHt, K, l, Rm, M, MHt):
    """``P = (I − K H) P (I − K H)ᵀ + K R Kᵀ`` in place for one run, as
    ``M = P − K (P Hᵀ)ᵀ`` and ``P = M − (M Hᵀ) Kᵀ + K R Kᵀ`` (symmetric by construction)."""
    n = P.shape[0]
    for i in range(n):
        for k in range(n):
            M[i, k] = P[i, k] - (K[i, 0] * PHt[k, 0] + K[i, 1] * PHt[k, 1] + K[i, 2] * PHt[k, 2])
    _times_ht(M, l, MHt)
    for i in range(n):
        for k in range(i, n):
            s = M[i, k]
            for j in range(3):
                KR = K[i, 0] * Rm[0, j] + K[i, 1] * Rm[1, j] + K[i, 2] * Rm[2, j]
                s += (KR - MHt[i, j]) * K[k, j]
            P[i, k] = s
            P[k, i] = s


@numba.njit(cache=True)
def _times_ht(A, l, out):
    """``out (n, 3) = A Hᵀ`` for ``H = [I₃, 0, −[l×], 0, 0, I₃]``: ``A[:, p] + A[:, ψ] [l×] + A[:, e]``."""
    for i in range(A.shape[0]):
        a0, a1, a2 = A[i, 6], A[i, 7], A[i, 8]
        out[i, 0] = A[i, 0] + a1 * l[2] - a2 * l[1] + A[i, 15]
        out[i, 1] = A[i, 1] - a0 * l[2] + a2 * l[0] + A[i, 16]
        out[i, 2] = A[i, 2] + a0 * l[1] - a1 * l[0] + A[i, 17]


@numba.njit(cache=True)
def _cholesky_fails(P, L):
    """The pivot at which the Cholesky factorization of ``P (n, n)`` fails (NaN too), else −1."""
    n = P.shape[0]
    for j in range(n):
        d = P[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return j
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, n):
            t = P[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / L[j, j]
    return -1


@numba.njit(cache=True)
def first_not_positive_definite(P):  # noqa: ANN001, ANN201
    """``(run, pivot)`` of the first covariance whose Cholesky factorization fails, else (−1, −1)."""
    L = np.zeros((P.shape[1], P.shape[1]))
    for r in range(P.shape[0]):
        j = _cholesky_fails(P[r], L)
        if j >= 0:
            return r, j
    return -1, -1
