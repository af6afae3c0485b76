"""The error-state Kalman filter's time update of ``cosim.nav.ekf``, batched over runs.

``propagate_covariance_kernel`` is ``ekf.error_dynamics`` + ``ekf.discretize`` +
``ekf.fix_error_discrete`` + ``ekf.predict`` with ``F_vψ`` at ``ekf.jacobian_specific_force``
(the measurement updates are ``cosim.nav._kernels.update``). Its loops skip the structural zeros,
because the 18 × 18 products (24 × 24 with turn-on bias states) dominate a campaign's cost, and
run eight runs at a time in vector lanes (``cosim.lanes``). Each run is computed
alone and in the same order whatever ``R`` (batch invariance); the tests check the kernel against
the readable numpy functions of ``cosim.nav.ekf``.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from cosim import lanes
from cosim.lanes import LANES, MIN_RUNS
from cosim.nav._kernels.scalar import (
    earth_rate_n,
    normal_gravity,
    quat_to_dcm,
    radii,
    transport_rate_n,
)

NUMBA_DEPENDS = {
    "cosim.lanes": "a05bf307539899f6",
    "cosim.nav._kernels.scalar": "dc8bea94ca4fe140",
}

# the error state the kernels are written for (cosim.nav.ekf): 15 navigation states, then the
# 3 GBAS fix-error states, then any turn-on bias states (ekf.StateLayout: the size from P, the
# first turn-on index of each triad or −1); the low-pass time and shrink factor of
# ekf.jacobian_specific_force
N_NAV_STATES = 15  # the navigation error states (the navigator's public P)
N_STATES = 18  # without turn-on bias states
SPECIFIC_FORCE_TAU_S = 1.0  # low-pass of the specific force in F: white noise 0.018 → 0.004 m/s²
SPECIFIC_FORCE_SHRINK = 6.0  # k of jacobian_specific_force: P(χ²(2) > 6) = 5 %


@numba.njit(cache=True)
def propagate_covariance_kernel(
    P, lat, lon, h, v, q, f_n_sum, f_lp, alpha, dt, tau_a, tau_g, qc, phi_f, C_fix, ia, ig
):
    """``error_dynamics`` + ``discretize`` + ``fix_error_discrete`` + ``predict``, in place.

    The same equations as the three numpy functions (the tests check that they agree), as loops
    that skip the structural zeros, because 15×15 products dominate the campaign cost: ``F``,
    ``Qg`` and the Jacobian one run at a time, ``Φ``, ``F Δt Qg`` and ``Φ P Φᵀ + Q`` for
    ``LANES`` runs at once in vector lanes (:func:`_discrete_lanes`, :func:`_predict_lanes`),
    each lane's sums in one run's order, so every run is bit for bit what it is alone (a lane
    past the last run repeats it, unused; a block of fewer than ``MIN_RUNS`` runs goes one run
    at a time, :func:`_discrete_run`, :func:`_predict_run`). ``P (R, n, n)`` is overwritten (``ia``, ``ig``: the first accelerometer and gyro
    turn-on state, −1 for none, ``ekf.StateLayout``); ``lat, h (R,)``, ``v (R, 3)``, ``q (R, 4)`` are the
    state at which ``F`` is evaluated (the navigator passes the mid-interval state, which keeps
    the time-varying ``F`` second-order accurate); ``lon`` is only checked; ``f_n_sum (R, 3)`` is
    ``∫ f̂_n dt`` over ``dt``, which updates the low-pass ``f_lp (R, 3)`` in place with gain
    ``alpha`` (1: start it), and ``F_vψ`` takes :func:`jacobian_specific_force` of ``f_lp`` and
    the covariance at the start of the interval; ``tau_a, tau_g (R, 3)``
    the Gauss–Markov times and ``qc (R, 12)`` the diagonal of ``Qc`` of each run; ``phi_f`` and
    ``C_fix (R, 3, 3)`` the fix-error transition and stationary covariance. Each run is computed
    alone and in the same order whatever ``R`` (batch invariance). Returns ``(run, state)`` of the
    first non-finite navigation state (state −1) or non-finite / non-positive variance, else
    (−1, −1).
    """
    n_runs, n = P.shape[0], P.shape[1]
    P_flat = P.reshape(-1)  # run r's P at r·n² (P is contiguous)
    lanes_used = n_runs >= MIN_RUNS
    # F, Φ, Qg, F Δt Qg, P and Φ P of LANES runs in the lane layout (cosim.lanes)
    size = n * n * LANES if lanes_used else 0
    F, Phi, Qg = np.zeros(size), np.zeros(size), np.zeros(size)
    FQ, P_l, PhiP = np.zeros(size), np.zeros(size), np.zeros(size)
    F_l, Qg_l = F.reshape((-1, n, LANES)), Qg.reshape((-1, n, LANES))  # [:, :, lane]: a run's
    no_cols = np.zeros((0, 0), np.int64), np.zeros(0, np.int64)
    cols, n_cols = _structure(n, ia, ig) if lanes_used else no_cols
    # and of one run, for a block of fewer than MIN_RUNS runs (R = 1, a batch's last block)
    F_1, Phi_1, Qg_1 = np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n))
    FQ_1, PhiP_1 = np.zeros((n, n)), np.zeros((n, n))
    C = np.zeros((3, 3))
    f_jac = np.zeros(3)
    bad_run, bad_state = -1, -1
    for r0 in range(0, n_runs, LANES):
        block = min(LANES, n_runs - r0)
        in_lanes = block >= MIN_RUNS
        for lane in range(LANES if in_lanes else block):
            r = min(r0 + lane, n_runs - 1)  # a lane past the last run repeats it, unused
            if r == r0 + lane:
                for i in range(3):
                    f_lp[r, i] += alpha * (f_n_sum[r, i] / dt - f_lp[r, i])
            _jacobian_force_run(
                f_lp[r],
                P[r],
                normal_gravity(math.sin(lat[r]), h[r]),
                (qc[r, 0] + qc[r, 1] + qc[r, 2]) / 3.0,
                f_jac,
                ia,
            )
            F_r = F_l[:, :, lane] if in_lanes else F_1
            Qg_r = Qg_l[:, :, lane] if in_lanes else Qg_1
            _fill_error_dynamics(
                F_r, C, lat[r], h[r], v[r], q[r], f_jac, tau_a[r], tau_g[r], ia, ig
            )
            _fill_noise(C, qc[r], Qg_r)
            if not in_lanes:
                _discrete_run(F_1, Qg_1, dt, phi_f, Phi_1, FQ_1, ia, ig)
                _predict_run(P[r], Phi_1, Qg_1, FQ_1, dt, PhiP_1)
        if in_lanes:
            lanes.pack(P_flat, r0, block, n * n, P_l)
            _discrete_lanes(F, Qg, dt, phi_f, cols, n_cols, Phi, FQ)
            _predict_lanes(P_l, Phi, Qg, FQ, dt, PhiP, n)
            lanes.unpack(P_l, P_flat, r0, block, n * n)
        for lane in range(block):
            r = r0 + lane
            for i in range(3):
                for j in range(3):
                    P[r, 15 + i, 15 + j] += C_fix[r, i, j] * (1.0 - phi_f * phi_f)
            if bad_run < 0:
                bad_state = _first_bad(lat[r], lon[r], h[r], v[r], q[r], P[r])
                if bad_state != -2:
                    bad_run = r
    return bad_run, (bad_state if bad_run >= 0 else -1)


@numba.njit(cache=True, inline="always")
def _jacobian_force_run(f_lp, P, gamma, q_a, out, ia):
    """:func:`jacobian_specific_force` for one run into ``out (3,)``; the accelerometer-bias
    error is ``δb_a + δb0_a`` (turn-on states from ``ia``, −1: none)."""
    var_b = P[9, 9] + P[10, 10] + P[11, 11]
    if ia >= 0:
        for i in range(3):
            var_b += P[ia + i, ia + i] + 2.0 * P[9 + i, ia + i]
    var = (
        gamma * gamma * 0.5 * (P[6, 6] + P[7, 7]) + var_b / 3.0 + q_a / (2.0 * SPECIFIC_FORCE_TAU_S)
    )
    fh2 = f_lp[0] * f_lp[0] + f_lp[1] * f_lp[1]
    s = max(0.0, 1.0 - SPECIFIC_FORCE_SHRINK * var / fh2) if fh2 > 0.0 else 0.0
    out[0], out[1], out[2] = s * f_lp[0], s * f_lp[1], f_lp[2]


@numba.njit(cache=True, inline="always")
def _fill_error_dynamics(F, C, lat, h, v, q, f_n, tau_a, tau_g, ia, ig):
    """``F`` of :func:`error_dynamics` (with ``StateLayout.with_turn_on``'s turn-on columns from
    ``ia``, ``ig``) and ``C = C_nb(q)`` for one run, into preallocated arrays: the entries that
    can be nonzero (:func:`_row_span`), all of them each time, so ``F`` starts zero once."""
    sL, cL = math.sin(lat), math.cos(lat)
    RN, RE = radii(sL)
    wie0, wie2 = earth_rate_n(sL, cL)
    wen0, wen1, wen2 = transport_rate_n(v[0], v[1], sL, cL, RN, RE, h)
    g = normal_gravity(sL, h)
    quat_to_dcm(q[0], q[1], q[2], q[3], C)
    _put_neg_skew(F, 0, 0, wen0, wen1, wen2)  # F_pp = −[ω_en×]
    _put_neg_skew(F, 3, 3, 2 * wie0 + wen0, wen1, 2 * wie2 + wen2)  # F_vv
    _put_neg_skew(F, 3, 6, f_n[0], f_n[1], f_n[2])  # F_vψ = −[f_n×]
    _put_neg_skew(F, 6, 6, wie0 + wen0, wen1, wie2 + wen2)  # F_ψψ = −[ω_in×]
    F[5, 2] = 2.0 * g / (math.sqrt(RN * RE) + h)  # F_vp
    F[6, 4], F[7, 3], F[8, 4] = -1.0 / (RE + h), 1.0 / (RN + h), sL / cL / (RE + h)  # F_ψv
    for i in range(3):
        F[i, 3 + i] = 1.0  # F_pv
        F[9 + i, 9 + i] = -1.0 / tau_a[i]  # F_aa
        F[12 + i, 12 + i] = -1.0 / tau_g[i]  # F_gg
        for j in range(3):
            F[3 + i, 9 + j] = -C[i, j]  # F_va
            F[6 + i, 12 + j] = -C[i, j]  # F_ψg
    for first, row in ((ia, 3), (ig, 6)):  # the turn-on biases drive δv, ψ alike
        if first >= 0:
            for i in range(3):
                for j in range(3):
                    F[row + i, first + j] = -C[i, j]


@numba.njit(cache=True)
def _structure(n, ia, ig):
    """The columns of ``F`` (:func:`_fill_error_dynamics`) each row can have nonzero, ascending:
    ``cols[i, :n_cols[i]]``; where a generic state (no zero velocity, rate, force or attitude
    entry) gives a nonzero, every other entry being exactly +0 in any state."""
    F, C = np.zeros((n, n)), np.zeros((3, 3))
    v, f = np.array([10.0, 20.0, 30.0]), np.array([1.0, 2.0, 3.0])
    q, tau = np.array([0.9, 0.3, 0.2, 0.1]), np.array([100.0, 200.0, 300.0])
    _fill_error_dynamics(F, C, 0.5, 100.0, v, q / math.sqrt(0.95), f, tau, tau, ia, ig)
    cols, n_cols = np.zeros((n, n), np.int64), np.zeros(n, np.int64)
    for i in range(n):
        for j in range(n):
            if F[i, j] != 0.0:
                cols[i, n_cols[i]] = j
                n_cols[i] += 1
    return cols, n_cols


@numba.njit(cache=True, inline="always")
def _fill_noise(C, qc, Qg):
    """``Qg = G Qc Gᵀ`` (as :func:`discretize`): ``C diag(q_a) Cᵀ``, ``C diag(q_g) Cᵀ``,
    ``diag(q_ba)``, ``diag(q_bg)``; its other entries are left as they are (zero)."""
    for i in range(3):
        Qg[9 + i, 9 + i] = qc[6 + i]
        Qg[12 + i, 12 + i] = qc[9 + i]
        for j in range(3):
            sa, sg = 0.0, 0.0
            for k in range(3):
                sa += C[i, k] * qc[k] * C[j, k]
                sg += C[i, k] * qc[3 + k] * C[j, k]
            Qg[3 + i, 3 + j], Qg[6 + i, 6 + j] = sa, sg


@numba.njit(cache=True)
def _discrete_lanes(F, Qg, dt, phi_f, cols, n_cols, Phi, FQ):
    """``Φ = I + F Δt + (F Δt)²/2`` with the exact fix-error transition ``φ_f``, and ``FQ = F Δt
    Qg`` (as :func:`discretize`), for the lanes' runs at once (flat lane layout, ``n`` states).

    The products run over ``F``'s structural nonzeros (:func:`_structure`), in each lane in the
    order the full products take them, row by row and ascending. The entries left out are +0:
    adding their ±0 products to an entry of ``Φ`` (never −0: it starts at +0 or 1) or of ``FQ``
    (starting at +0) would change no bit, so each lane is the full product's bit for bit, with
    no test of which entries are zero (they differ between the lanes).
    """
    n, w = n_cols.size, LANES
    dt_v, half = lanes.splat(dt), lanes.splat(0.5)
    Phi[:] = 0.0
    FQ[:] = 0.0
    for i in range(n):
        lanes.store(Phi, (i * n + i) * w, lanes.splat(1.0))
        for c in range(n_cols[i]):
            j = cols[i, c]
            fij = lanes.mul(lanes.load(F, (i * n + j) * w), dt_v)
            ij = (i * n + j) * w
            lanes.store(Phi, ij, lanes.add(lanes.load(Phi, ij), fij))
            half_fij = lanes.mul(half, fij)
            for d in range(n_cols[j]):
                k = cols[j, d]
                ik = (i * n + k) * w
                term = lanes.mul(lanes.mul(half_fij, lanes.load(F, (j * n + k) * w)), dt_v)
                lanes.store(Phi, ik, lanes.add(lanes.load(Phi, ik), term))
            if 3 <= j < N_NAV_STATES:  # Qg is 3×3 block diagonal on the navigation states
                for k in range(j - j % 3, j - j % 3 + 3):
                    ik = (i * n + k) * w
                    term = lanes.mul(fij, lanes.load(Qg, (j * n + k) * w))
                    lanes.store(FQ, ik, lanes.add(lanes.load(FQ, ik), term))
    for i in range(15, 18):  # exact fix-error transition (F, Qg are zero there)
        lanes.store(Phi, (i * n + i) * w, lanes.splat(phi_f))


@numba.njit(cache=True)
def _predict_lanes(P, Phi, Qg, FQ, dt, PhiP, n):
    """``P = Φ P Φᵀ + Qg Δt + (F Qg + Qg Fᵀ) Δt²/2`` in place for the lanes' runs (flat lane
    layout), each lane's sums in the order of one run's loops (:func:`_predict_run`).

    The bias, fix-error and turn-on rows of Φ are diagonal (F_aa, F_gg, φ_f, 1); the 9 others
    are dense over the 15 navigation and the turn-on columns (the fix error does not drive the
    INS errors). Their products go in 3 × 3 blocks of entries (:func:`_products_3x3`).
    """
    m, w = N_NAV_STATES, LANES
    z = lanes.splat(0.0)
    zeros = (z, z, z), (z, z, z), (z, z, z)
    for i in range(0, 9, 3):  # Φ P, the dense rows
        for k in range(0, n, 3):
            s = _products_3x3(Phi, P, i, k, n, n, 1, m, zeros)
            for a in range(3):
                for b in range(3):
                    lanes.store(PhiP, ((i + a) * n + k + b) * w, s[a][b])
    for i in range(9, n):  # Φ P, the diagonal rows
        for k in range(n):
            p_ik = lanes.load(P, (i * n + k) * w)
            lanes.store(PhiP, (i * n + k) * w, lanes.mul(lanes.load(Phi, (i * n + i) * w), p_ik))
    if n > N_STATES:  # the turn-on columns of the 9 dense rows (a pass of its own: the 18-state
        for i in range(9):  # loop above stays as lean as without them)
            for k in range(n):
                s1 = lanes.load(PhiP, (i * n + k) * w)
                for j in range(N_STATES, n):
                    s1 = lanes.add(
                        s1,
                        lanes.mul(lanes.load(Phi, (i * n + j) * w), lanes.load(P, (j * n + k) * w)),
                    )
                lanes.store(PhiP, (i * n + k) * w, s1)
    dt_v, half_dt = lanes.splat(dt), lanes.splat(0.5 * dt)
    for i in range(0, 9, 3):  # (Φ P) Φᵀ + Q, the 3 × 3 blocks on and above the diagonal of the
        for k in range(i, 9, 3):  # dense rows; in the diagonal blocks, the upper triangle kept
            s = _products_3x3(
                PhiP, Phi, i, k, n, 1, n, m, _noise_3x3(Qg, FQ, i, k, n, dt_v, half_dt)
            )
            for a in range(3):
                for b in range(3):
                    if k + b >= i + a:
                        lanes.store(P, ((i + a) * n + k + b) * w, s[a][b])
                        lanes.store(P, ((k + b) * n + i + a) * w, s[a][b])
    for i in range(n):  # … and where Φ's row k is diagonal
        for k in range(max(i, 9), n):
            s1 = _noise_at(Qg, FQ, i, k, n, dt_v, half_dt)
            s1 = lanes.add(
                s1,
                lanes.mul(lanes.load(PhiP, (i * n + k) * w), lanes.load(Phi, (k * n + k) * w)),
            )
            lanes.store(P, (i * n + k) * w, s1)
            lanes.store(P, (k * n + i) * w, s1)
    if n > N_STATES:
        for i in range(9):
            for k in range(i, 9):
                s1 = lanes.load(P, (i * n + k) * w)
                for j in range(N_STATES, n):
                    s1 = lanes.add(
                        s1,
                        lanes.mul(
                            lanes.load(PhiP, (i * n + j) * w), lanes.load(Phi, (k * n + j) * w)
                        ),
                    )
                lanes.store(P, (i * n + k) * w, s1)
                lanes.store(P, (k * n + i) * w, s1)


@numba.njit(cache=True, inline="always")
def _noise_at(Qg, FQ, i, k, n, dt_v, half_dt):
    """``Qg Δt + (FQ + FQᵀ) Δt/2`` at ``(i, k)`` (``FQ = F Δt Qg``), in lanes."""
    w = LANES
    fq = lanes.add(lanes.load(FQ, (i * n + k) * w), lanes.load(FQ, (k * n + i) * w))
    return lanes.add(lanes.mul(lanes.load(Qg, (i * n + k) * w), dt_v), lanes.mul(half_dt, fq))


@numba.njit(cache=True, inline="always")
def _noise_3x3(Qg, FQ, i, k, n, dt_v, half_dt):
    """:func:`_noise_at` on the 3 × 3 block at ``(i, k)``."""
    return (
        (
            _noise_at(Qg, FQ, i, k, n, dt_v, half_dt),
            _noise_at(Qg, FQ, i, k + 1, n, dt_v, half_dt),
            _noise_at(Qg, FQ, i, k + 2, n, dt_v, half_dt),
        ),
        (
            _noise_at(Qg, FQ, i + 1, k, n, dt_v, half_dt),
            _noise_at(Qg, FQ, i + 1, k + 1, n, dt_v, half_dt),
            _noise_at(Qg, FQ, i + 1, k + 2, n, dt_v, half_dt),
        ),
        (
            _noise_at(Qg, FQ, i + 2, k, n, dt_v, half_dt),
            _noise_at(Qg, FQ, i + 2, k + 1, n, dt_v, half_dt),
            _noise_at(Qg, FQ, i + 2, k + 2, n, dt_v, half_dt),
        ),
    )


@numba.njit(cache=True, inline="always")
def _products_3x3(A, B, i, k, n, bj, bk, m, s):
    """``s[a][b] + Σ_{j < m} A[i + a, j] · B[j·bj + (k + b)·bk]`` for ``a, b < 3``, in lanes,
    each sum over ascending ``j`` (flat lane layout, ``n`` columns). Nine accumulators in
    registers load each ``A`` and ``B`` entry once for three products, where one sum at a time
    loads two entries a product: the loads, not the arithmetic, bound that loop."""
    w = LANES
    ld, add, mul = lanes.load, lanes.add, lanes.mul
    (s00, s01, s02), (s10, s11, s12), (s20, s21, s22) = s
    for j in range(m):
        b0 = ld(B, (j * bj + k * bk) * w)
        b1 = ld(B, (j * bj + (k + 1) * bk) * w)
        b2 = ld(B, (j * bj + (k + 2) * bk) * w)
        a0, a1, a2 = (
            ld(A, (i * n + j) * w),
            ld(A, ((i + 1) * n + j) * w),
            ld(A, ((i + 2) * n + j) * w),
        )
        s00, s01, s02 = add(s00, mul(a0, b0)), add(s01, mul(a0, b1)), add(s02, mul(a0, b2))
        s10, s11, s12 = add(s10, mul(a1, b0)), add(s11, mul(a1, b1)), add(s12, mul(a1, b2))
        s20, s21, s22 = add(s20, mul(a2, b0)), add(s21, mul(a2, b1)), add(s22, mul(a2, b2))
    return (s00, s01, s02), (s10, s11, s12), (s20, s21, s22)


@numba.njit(cache=True)
def _discrete_run(F, Qg, dt, phi_f, Phi, FQ, ia, ig):
    """:func:`_discrete_lanes` for one run: ``Φ = I + F Δt + (F Δt)²/2`` with ``φ_f`` and ``FQ = F
    Δt Qg`` (as :func:`discretize`).

    The products run over the columns :func:`_row_span` says can be nonzero: every other
    entry of ``F`` is exactly +0, and adding its (±0) product to an entry of ``Φ`` (never −0: it
    starts at +0 or 1) leaves the entry as it was, so ``Φ`` is bit for bit the full product's.
    """
    n = F.shape[0]
    Phi[:] = 0.0
    for i in range(n):
        Phi[i, i] = 1.0
        lo, hi, t = _row_span(i, ia, ig)
        for part in range(2):
            a, b = (lo, hi) if part == 0 else ((t, t + 3) if t >= 0 else (0, 0))
            for j in range(a, b):
                fij = F[i, j] * dt
                if fij != 0.0:
                    Phi[i, j] += fij
                    lo_j, hi_j, t_j = _row_span(j, ia, ig)
                    for k in range(lo_j, hi_j):
                        Phi[i, k] += 0.5 * fij * F[j, k] * dt
                    if t_j >= 0:
                        for k in range(t_j, t_j + 3):
                            Phi[i, k] += 0.5 * fij * F[j, k] * dt
    FQ[:] = 0.0  # Qg is 3×3 block diagonal, nonzero on the 15 navigation states only
    for i in range(n):
        lo, hi, _ = _row_span(i, ia, ig)
        for j in range(max(lo, 3), min(hi, N_NAV_STATES)):
            fij = F[i, j] * dt
            if fij != 0.0:
                b = j - j % 3
                for k in range(b, b + 3):
                    FQ[i, k] += fij * Qg[j, k]
    for i in range(15, 18):
        Phi[i, i] = phi_f  # exact fix-error transition (F, Qg are zero there)


@numba.njit(cache=True, inline="always")
def _row_span(j, ia, ig):
    """The columns ``[lo, hi)`` of row ``j`` of ``F`` (:func:`_fill_error_dynamics`) that can be
    nonzero, and the first of its three turn-on columns (−1: none): ``F_pp, F_pv``; ``F_vp …
    F_va``; ``F_ψv … F_ψg``; the bias diagonals; none for the fix-error and turn-on rows."""
    if j < 3:
        return 0, 6, -1
    if j < 6:
        return 2, 12, ia
    if j < 9:
        return 3, 15, ig
    if j < N_NAV_STATES:
        return j, j + 1, -1
    return 0, 0, -1


@numba.njit(cache=True)
def _predict_run(P, Phi, Qg, FQ, dt, PhiP):
    """``P = Φ P Φᵀ + Qg Δt + (F Qg + Qg Fᵀ) Δt²/2`` in place for one run.

    The bias, fix-error and turn-on rows of Φ are diagonal (F_aa, F_gg, φ_f, 1); the 9 others
    are dense over the 15 navigation and the turn-on columns (the fix error does not drive the
    INS errors).
    """
    n, m = P.shape[0], N_NAV_STATES
    for i in range(n):
        for k in range(n):
            s = 0.0
            if i < 9:
                for j in range(m):
                    s += Phi[i, j] * P[j, k]
            else:
                s = Phi[i, i] * P[i, k]
            PhiP[i, k] = s
    if n > N_STATES:  # the turn-on columns of the 9 dense rows (a pass of its own: the 18-state
        for i in range(9):  # loop above stays as lean as without them)
            for k in range(n):
                s = PhiP[i, k]
                for j in range(N_STATES, n):
                    s += Phi[i, j] * P[j, k]
                PhiP[i, k] = s
    for i in range(n):
        for k in range(i, n):
            s = Qg[i, k] * dt + 0.5 * dt * (FQ[i, k] + FQ[k, i])
            if k < 9:
                for j in range(m):
                    s += PhiP[i, j] * Phi[k, j]
            else:
                s += PhiP[i, k] * Phi[k, k]
            P[i, k] = s
            P[k, i] = s
    if n > N_STATES:
        for i in range(9):
            for k in range(i, 9):
                s = P[i, k]
                for j in range(N_STATES, n):
                    s += PhiP[i, j] * Phi[k, j]
                P[i, k] = s
                P[k, i] = s


@numba.njit(cache=True, inline="always")
def _first_bad(lat, lon, h, v, q, P):
    """−1: the navigation state is not finite; i: variance i is not finite and > 0; else −2."""
    ok = math.isfinite(lat) and math.isfinite(lon) and math.isfinite(h)
    for i in range(3):
        ok = ok and math.isfinite(v[i])
    for i in range(4):
        ok = ok and math.isfinite(q[i])
    if not ok:
        return -1
    for i in range(P.shape[0]):
        if not (P[i, i] > 0.0 and math.isfinite(P[i, i])):
            return i
    return -2


@numba.njit(cache=True, inline="always")
def _put_neg_skew(M, i, j, x, y, z):
    """``M[i:i+3, j:j+3] = −[(x, y, z)×]``."""
    M[i, j + 1], M[i, j + 2] = z, -y
    M[i + 1, j], M[i + 1, j + 2] = -z, x
    M[i + 2, j], M[i + 2, j + 1] = y, -x
