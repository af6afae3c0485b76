"""The integrity monitor's per-epoch kernel (numba), behind ``cosim.nav.integrity``.

Scalar arithmetic run by run, in the same order whatever the batch, except the coasting chains'
covariance steps, which go eight runs at a time in vector lanes (``cosim.lanes``),
each lane's sums in one run's order: run ``i`` is bit-identical for any ``R`` (the
batch-invariance tests). The readable equations, and the numpy reference
functions the tests compare with, are in ``cosim.nav.integrity``.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from cosim import lanes
from cosim.lanes import LANES, MIN_RUNS

NUMBA_DEPENDS = {"cosim.lanes": "a05bf307539899f6"}

# protection-level methods (columns of the outputs)
M_EKF, M_PAPER, M_AEKF = 0, 1, 2
N_METHODS = 3
AXES = 2  # 0 vertical (DO-253: up + along-track · tan GPA), 1 lateral (right of the course)

# columns of the monitor state (R, N_STATE), per run
T_FIX = 0  # time of the last accepted fix (−inf: none yet)
BU = 1  # ekf bias rate ρ·√λmax(P_ba) at the fix [m/s²]
PL_FIX = 2  # (2,) PL of the fix at the antenna: max(GBAS PL, K σ_ant)
SIG_FIX = 4  # (2,) σ of the fix at the antenna: max(GBAS σ, σ_ant)
SANT_FIX = 6  # (2,) the navigator's antenna variance at the fix [m²]
CPV = 8  # (2,) |cov(p_ant, v)| at the fix along each axis (analytic_ekf) [m²/s]
MAX_SIG = 10  # (3 methods, 2 axes) coast maxima of σ
MAX_BIAS = 16  # (2,) coast maxima of the ekf bias term
MAX_B = 18  # (2,) coast maxima of the lever-arm terms
L_FIX = 20  # (3,) estimated lever arm (protected point → antenna) in NED at the fix
CH_PAPER = 23  # (3, 3) the paper-seeded vertical chain [b, v, h]
CH_V = 32  # (3, 3) the navigator-seeded vertical chain
CH_X = 41  # (5, 5) the navigator-seeded along-track chain [b_g, θ, b_a, v, p]
CH_Y = 66  # (5, 5) the navigator-seeded lateral chain
STEP = 91  # coast epochs propagated so far
N_STATE = 92


def initial_state(r: int) -> np.ndarray:
    """No fix yet: ``t_fix = -inf`` (every other column 0)."""
    state = np.zeros((r, N_STATE))
    state[:, T_FIX] = -np.inf
    return state


@numba.njit(cache=True, inline="always")
def _max(a: float, b: float) -> float:
    """``np.maximum`` of two scalars (NaN if either is NaN)."""
    return a if (a >= b or a != a) else b


@numba.njit(cache=True, inline="always")
def lambda_max_sym3(P, o):  # noqa: ANN001, ANN201
    """λmax of the symmetric part of the 3 × 3 block ``P[o:o+3, o:o+3]`` (Smith 1961, closed
    form: the trigonometric solution of the characteristic cubic)."""
    a00, a11, a22 = P[o, o], P[o + 1, o + 1], P[o + 2, o + 2]
    a01 = 0.5 * (P[o, o + 1] + P[o + 1, o])
    a02 = 0.5 * (P[o, o + 2] + P[o + 2, o])
    a12 = 0.5 * (P[o + 1, o + 2] + P[o + 2, o + 1])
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


@numba.njit(cache=True, inline="always")
def _quad3(P, i, j, a0, a1, a2, b0, b1, b2):  # noqa: ANN001, ANN202
    """``aᵀ P[i:i+3, j:j+3] b``."""
    s = 0.0
    a = (a0, a1, a2)
    b = (b0, b1, b2)
    for m in range(3):
        for n in range(3):
            s += a[m] * P[i + m, j + n] * b[n]
    return s


@numba.njit(cache=True, inline="always")
def antenna_var(P, w0, w1, w2, l0, l1, l2):  # noqa: ANN001, ANN201
    """Variance of ``wᵀ δp_ant`` with ``δp_ant = δp + ψ × l`` (the position the fixes measure):
    ``aᵀ P a`` over (δp, ψ) with ``a_p = w``, ``a_ψ = l × w`` (linear in ψ)."""
    c0, c1, c2 = l1 * w2 - l2 * w1, l2 * w0 - l0 * w2, l0 * w1 - l1 * w0
    return (
        _quad3(P, 0, 0, w0, w1, w2, w0, w1, w2)
        + 2.0 * _quad3(P, 0, 6, w0, w1, w2, c0, c1, c2)
        + _quad3(P, 6, 6, c0, c1, c2, c0, c1, c2)
    )


@numba.njit(cache=True, inline="always")
def antenna_cov_pv(P, w0, w1, w2, l0, l1, l2):  # noqa: ANN001, ANN201
    """``cov(wᵀ δp_ant, wᵀ δv)``."""
    c0, c1, c2 = l1 * w2 - l2 * w1, l2 * w0 - l0 * w2, l0 * w1 - l1 * w0
    return _quad3(P, 0, 3, w0, w1, w2, w0, w1, w2) + _quad3(P, 6, 3, c0, c1, c2, w0, w1, w2)


@numba.njit(cache=True, inline="always")
def heading_lever_bound(w0, w1, l0, l1, psi_max):  # noqa: ANN001, ANN201
    """``max |w_hᵀ (I − R(−ψ)) l_h|`` over ``|ψ| ≤ psi_max`` (rotation about the down axis;
    no small-angle assumption): the error the heading error puts on a point ``l`` away.

    With ``d = w_h·l_h = A cos α``, ``x = w_h × l_h = A sin α`` (``A = |w||l|``) the term is
    ``|d − A cos(α + ψ)|``; its maximum over the interval is where ``cos(α + ψ)`` is extreme:
    an end, ``A cos(α ± ψ_m) = d cos ψ_m ∓ x sin ψ_m``, or 1 where the interval holds
    ``α + ψ = 0`` (``|α| ≤ ψ_m``: ``d ≥ A cos ψ_m``), −1 where it holds ±π (``d ≤ −A cos ψ_m``).
    One sine and cosine of ``ψ_m``, no angle ``α``.
    """
    a = math.hypot(w0, w1) * math.hypot(l0, l1)
    if a == 0.0 or psi_max <= 0.0:
        return 0.0
    pm = min(psi_max, math.pi)
    cp, sp = math.cos(pm), math.sin(pm)
    d, x = w0 * l0 + w1 * l1, abs(w0 * l1 - w1 * l0)
    top = a if d >= a * cp else d * cp + x * sp  # A · max cos(α + ψ)
    bottom = -a if d <= -a * cp else d * cp - x * sp  # A · min cos(α + ψ)
    return max(d - bottom, top - d)


@numba.njit(cache=True, inline="always")
def _chain_step(C, o, n, phi, qd, tmp):  # noqa: ANN001, ANN202
    """``C ← Φ C Φᵀ + Q_d`` for the ``n × n`` chain stored row-major at ``C[o:o+n²]``."""
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += phi[i, k] * C[o + k * n + j]
            tmp[i, j] = s
    for i in range(n):
        for j in range(n):
            s = qd[i, j]
            for k in range(n):
                s += tmp[i, k] * phi[j, k]
            C[o + i * n + j] = s


@numba.njit(cache=True, inline="always")
def monitor_step(
    t_s,
    fix,
    g_pl,
    g_sig,
    P,
    lever,
    lever_jac,
    al,
    state,
    dirs,
    k_ffmd,
    k_md,
    ba_prior_var,
    protect_cg,
    b1_0_var,
    dt_epoch,
    phi3,
    qd3,
    phi5,
    qd5,
    tan_gpa,
    chosen,
):  # noqa: ANN001, ANN201
    """One epoch of every run: update ``state (R, N_STATE)`` in place; return the protection
    levels ``pl (R, 3, 2)`` of every method and axis [m], the alerts ``(R, 2)`` of the ``chosen``
    method, and the coast time ``(R,)`` [s] (0 with an accepted fix, +inf before the first).

    ``fix (R',)`` an accepted fix now; ``g_pl, g_sig (R', 2)`` GBAS PL and σ (vertical,
    lateral); ``P (R, 15, 15)``; ``lever (R, 3)`` NED vector from the protected point to the
    antenna (0 when the antenna is protected: then only the coast rotation term applies);
    ``lever_jac (R, 3)`` the lever arm of the fix's row (the antenna's ``H P Hᵀ``);
    ``al (R', 2)`` VAL, LAL; ``dirs (3, 3)`` rows: vertical DO-253 direction on the NED error,
    the lateral unit vector, the along-track unit vector; R' is 1 (broadcast) or R.
    """
    n_runs = P.shape[0]
    pl = np.empty((n_runs, N_METHODS, AXES))
    alert = np.empty((n_runs, AXES), np.bool_)
    coast = np.empty(n_runs)
    tmp = np.empty((5, 5))
    # what the first pass leaves the last: σ² of the antenna and the lever-arm term per axis
    sant, b_now = np.empty((n_runs, AXES)), np.empty((n_runs, AXES))
    psi, steps = np.empty(n_runs), np.zeros(n_runs, np.int64)  # K σ_ψ; chain steps due
    sig = np.empty(N_METHODS)
    wv0, wv1, wv2 = dirs[0, 0], dirs[0, 1], dirs[0, 2]
    wnorm_v = math.sqrt(wv0 * wv0 + wv1 * wv1 + wv2 * wv2)
    for i in range(n_runs):  # the fix, the terms at this epoch, the chain steps due
        st = state[i]
        f = fix[min(i, fix.size - 1)]
        l0, l1, l2 = lever[i, 0], lever[i, 1], lever[i, 2]
        j0, j1, j2 = lever_jac[i, 0], lever_jac[i, 1], lever_jac[i, 2]
        for a in range(AXES):
            sant[i, a] = max(antenna_var(P[i], dirs[a, 0], dirs[a, 1], dirs[a, 2], j0, j1, j2), 0.0)
        # the lever-arm term: heading error bounded by K σ_ψ, no small-angle assumption
        psi_max = k_ffmd * math.sqrt(max(P[i, 8, 8], 0.0))
        psi[i] = psi_max
        b_now[i, 0], b_now[i, 1] = 0.0, 0.0
        if protect_cg:
            # the CG estimate is the antenna's minus the lever arm's conditional mean
            # l̄ = l̂ − (1 − c̄) l_h (ekf.lever_arm_mean): |wᵀ(l̄ − l)| ≤ |wᵀ(l̂ − l)| + (1 − c̄)|wᵀ l_h|
            shrink = -math.expm1(-0.5 * max(P[i, 8, 8], 0.0))  # 1 − c̄
            for a in range(AXES):
                b = heading_lever_bound(dirs[a, 0], dirs[a, 1], l0, l1, psi_max)
                b += shrink * abs(dirs[a, 0] * l0 + dirs[a, 1] * l1)
                # tilt part, linear: wᵀ (ψ_t × l) = ψ_tᵀ (l × w)
                c0 = l1 * dirs[a, 2] - l2 * dirs[a, 1]
                c1 = l2 * dirs[a, 0] - l0 * dirs[a, 2]
                tv = c0 * c0 * P[i, 6, 6] + 2.0 * c0 * c1 * P[i, 6, 7] + c1 * c1 * P[i, 7, 7]
                b_now[i, a] = b + k_ffmd * math.sqrt(max(tv, 0.0))
        if f:  # store the fix; restart the coast maxima (eq. 5's max over [0, T] includes it)
            gp = g_pl[min(i, g_pl.shape[0] - 1)]
            gs = g_sig[min(i, g_sig.shape[0] - 1)]
            lam = max(lambda_max_sym3(P[i], 9), 0.0)  # λmax(P_ba): any direction
            rho = 1.0 if ba_prior_var < 0.0 else min(1.0, lam / ba_prior_var)
            st[T_FIX], st[BU], st[STEP] = t_s, rho * math.sqrt(lam), 0.0
            st[L_FIX], st[L_FIX + 1], st[L_FIX + 2] = l0, l1, l2
            for a in range(AXES):
                st[PL_FIX + a] = _max(gp[a], k_ffmd * math.sqrt(sant[i, a]))
                st[SIG_FIX + a] = _max(gs[a], math.sqrt(sant[i, a]))
                st[SANT_FIX + a] = sant[i, a]
                st[MAX_BIAS + a], st[MAX_B + a] = 0.0, 0.0
                for m in range(N_METHODS):
                    st[MAX_SIG + 2 * m + a] = st[SIG_FIX + a]
            _seed_chains(st, P[i], dirs, j0, j1, j2, b1_0_var, lam)
        dt = 0.0 if f else t_s - st[T_FIX]
        coast[i] = dt
        if not f and math.isfinite(dt):  # chains advance one epoch at a time
            steps[i] = int(round(dt / dt_epoch)) - int(st[STEP])
    _advance_chains(state, steps, phi3, qd3, phi5, qd5, tmp)
    for i in range(n_runs):  # the protection levels
        st, f, dt = state[i], fix[min(i, fix.size - 1)], coast[i]
        if not math.isfinite(dt):  # no fix yet
            for m in range(N_METHODS):
                for a in range(AXES):
                    pl[i, m, a] = math.inf
            for a in range(AXES):
                alert[i, a] = True
            continue
        if f:
            for m in range(N_METHODS):
                for a in range(AXES):
                    pl[i, m, a] = st[PL_FIX + a] + b_now[i, a]
        else:
            # the lever arm rotated since the fix (attitude changes) under the heading error
            dlx, dly = lever[i, 0] - st[L_FIX], lever[i, 1] - st[L_FIX + 1]
            b_rot = 2.0 * math.sin(0.5 * min(psi[i], math.pi)) * math.hypot(dlx, dly)
            bias = 0.5 * dt * dt * st[BU]
            for a in range(AXES):
                st[MAX_B + a] = _max(st[MAX_B + a], b_now[i, a] + b_rot)
                st[MAX_BIAS + a] = _max(st[MAX_BIAS + a], bias * (wnorm_v if a == 0 else 1.0))
                sig[M_EKF] = math.sqrt(
                    sant[i, a] + max(0.0, st[SIG_FIX + a] ** 2 - st[SANT_FIX + a])
                )
                sig[M_PAPER] = math.sqrt(st[SIG_FIX + a] ** 2 + max(st[CH_PAPER + 8], 0.0))
                if a == 0:
                    var = st[CH_V + 8] + tan_gpa * tan_gpa * st[CH_X + 24]
                else:
                    var = st[CH_Y + 24]
                sig[M_AEKF] = math.sqrt(
                    st[SIG_FIX + a] ** 2 + max(var, 0.0) + 2.0 * dt * st[CPV + a]
                )
                for m in range(N_METHODS):
                    k = MAX_SIG + 2 * m + a
                    st[k] = _max(st[k], sig[m])
                    pl_ant = _max(
                        k_ffmd * st[k], st[PL_FIX + a] + k_md * (st[k] - st[SIG_FIX + a])
                    )  # eq. (5): H0, or the last fix's H1 bound carried through the coast
                    if m == M_EKF:
                        pl_ant += st[MAX_BIAS + a]
                    pl[i, m, a] = pl_ant + st[MAX_B + a]
        for a in range(AXES):
            alert[i, a] = not pl[i, chosen, a] <= al[min(i, al.shape[0] - 1), a]
    return pl, alert, coast


@numba.njit(cache=True)
def _advance_chains(state, steps, phi3, qd3, phi5, qd5, tmp):  # noqa: ANN001, ANN202
    """Each run's four chains (``state (R, N_STATE)``) ``steps (R,)`` epochs on, ``STEP``
    counted: one run at a time in a block of fewer than ``MIN_RUNS`` runs, else ``LANES`` runs
    at once in vector lanes (:func:`_chain_step_lanes`), each lane's sums in one run's order,
    a lane written back only when its run steps, so every run is what it is alone."""
    n_runs, w = state.shape[0], LANES
    flat = state.reshape(-1)  # run r's state at r · N_STATE (state is contiguous)
    layout, tmp_l = np.zeros(N_STATE * w), np.zeros(25 * w)
    for r0 in range(0, n_runs, w):
        block = min(w, n_runs - r0)
        while steps[r0 : r0 + block].max() > 0:
            if block < MIN_RUNS:
                for r in range(r0, r0 + block):
                    if steps[r] > 0:
                        st = state[r]
                        _chain_step(st, CH_PAPER, 3, phi3, qd3, tmp)
                        _chain_step(st, CH_V, 3, phi3, qd3, tmp)
                        _chain_step(st, CH_X, 5, phi5, qd5, tmp)
                        _chain_step(st, CH_Y, 5, phi5, qd5, tmp)
                        st[STEP] += 1.0
                        steps[r] -= 1
                continue
            lanes.pack(flat, r0, block, N_STATE, layout)
            _chain_step_lanes(layout, CH_PAPER, 3, phi3, qd3, tmp_l)
            _chain_step_lanes(layout, CH_V, 3, phi3, qd3, tmp_l)
            _chain_step_lanes(layout, CH_X, 5, phi5, qd5, tmp_l)
            _chain_step_lanes(layout, CH_Y, 5, phi5, qd5, tmp_l)
            for lane in range(block):
                r = r0 + lane
                if steps[r] > 0:
                    for k in range(CH_PAPER, STEP):
                        state[r, k] = layout[k * w + lane]
                    state[r, STEP] += 1.0
                    steps[r] -= 1


@numba.njit(cache=True, inline="always")
def _chain_step_lanes(S, o, n, phi, qd, tmp):  # noqa: ANN001, ANN202
    """:func:`_chain_step` for ``LANES`` runs at once: ``S`` their states, ``tmp (n², )`` scratch,
    in the lane layout (``cosim.lanes``); ``Φ``, ``Q_d`` are every run's."""
    w = LANES
    for i in range(n):
        for j in range(n):
            s = lanes.splat(0.0)
            for k in range(n):
                s = lanes.add(
                    s, lanes.mul(lanes.splat(phi[i, k]), lanes.load(S, (o + k * n + j) * w))
                )
            lanes.store(tmp, (i * n + j) * w, s)
    for i in range(n):
        for j in range(n):
            s = lanes.splat(qd[i, j])
            for k in range(n):
                s = lanes.add(
                    s, lanes.mul(lanes.load(tmp, (i * n + k) * w), lanes.splat(phi[j, k]))
                )
            lanes.store(S, (o + i * n + j) * w, s)


@numba.njit(cache=True, inline="always")
def _seed_chains(st, P, dirs, l0, l1, l2, b1_0_var, lam_ba):  # noqa: ANN001, ANN202
    """The analytic chains at a fix: the paper's seed, and the navigator's covariance seed."""
    for k in range(CH_PAPER, STEP):
        st[k] = 0.0
    st[CH_PAPER + 0] = b1_0_var  # b1(0) ~ N(0, σ0²/K), v(0) = 0, h(0) = 0 (paper Fig. 1–2)
    lam_bg = max(lambda_max_sym3(P, 12), 0.0)
    # vertical: b_a, v_up; the position enters as σ_fix (the GBAS density, section III.B)
    st[CH_V + 0] = lam_ba
    st[CH_V + 4] = max(P[5, 5], 0.0)
    st[CPV + 0] = abs(antenna_cov_pv(P, dirs[0, 0], dirs[0, 1], dirs[0, 2], l0, l1, l2))
    st[CPV + 1] = abs(antenna_cov_pv(P, dirs[1, 0], dirs[1, 1], dirs[1, 2], l0, l1, l2))
    for c, row in ((CH_X, 2), (CH_Y, 1)):
        w0, w1 = dirs[row, 0], dirs[row, 1]
        # the tilt that turns gravity into an acceleration along w: about e_D × w = (−w1, w0, 0)
        e0, e1 = -w1, w0
        st[c + 0] = lam_bg
        st[c + 6] = max(e0 * e0 * P[6, 6] + 2.0 * e0 * e1 * P[6, 7] + e1 * e1 * P[7, 7], 0.0)
        st[c + 12] = lam_ba
        st[c + 18] = max(w0 * w0 * P[3, 3] + 2.0 * w0 * w1 * P[3, 4] + w1 * w1 * P[4, 4], 0.0)


@numba.njit(cache=True)
def monitor_steps(
    t_s,
    fix,
    g_pl,
    g_sig,
    P,
    lever,
    lever_jac,
    al,
    state,
    dirs,
    k_ffmd,
    k_md,
    ba_prior_var,
    protect_cg,
    b1_0_var,
    dt_epoch,
    phi3,
    qd3,
    phi5,
    qd5,
    tan_gpa,
    chosen,
):  # noqa: ANN001, ANN201
    """:func:`monitor_step` over ``N`` epochs in turn: ``t_s (N,)``, every other per-epoch input
    with a leading epoch axis (``fix (N, R')``, ``g_pl, g_sig, al (N, R', 2)``, ``P (N, R, 15,
    15)``, ``lever, lever_jac (N, R, 3)``); returns ``pl (N, R, 3, 2)``, ``alert (N, R, 2)``, ``coast (N,
    R)``, each epoch's output as :func:`monitor_step` returns it."""
    n_epochs, n_runs = P.shape[0], P.shape[1]
    pl = np.empty((n_epochs, n_runs, N_METHODS, AXES))
    alert = np.empty((n_epochs, n_runs, AXES), np.bool_)
    coast = np.empty((n_epochs, n_runs))
    for k in range(n_epochs):
        pl[k], alert[k], coast[k] = monitor_step(
            t_s[k],
            fix[k],
            g_pl[k],
            g_sig[k],
            P[k],
            lever[k],
            lever_jac[k],
            al[k],
            state,
            dirs,
            k_ffmd,
            k_md,
            ba_prior_var,
            protect_cg,
            b1_0_var,
            dt_epoch,
            phi3,
            qd3,
            phi5,
            qd5,
            tan_gpa,
            chosen,
        )
    return pl, alert, coast
