"""Test support for the navigator: an exact synthetic flight, IMU errors and GBAS-like fixes.

The synthetic flight is a decelerating descent with S-turns (banked up to ~20°) and a varying flight
path angle. Velocity and Euler angles are analytic functions of time; position is integrated
from them to 1e-13 relative, and the specific force and inertial rate follow from the NED
navigation equations (Groves 2nd ed. ch. 5), so the IMU increments ``∫ w_ib^b dt`` and ``∫ f^b dt`` are
computed by 5-point Gauss–Legendre quadrature of smooth functions: exact to ~1e-15. This is an
independent truth for the mechanization (it shares only the earth model of ``cosim.geo``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.integrate import solve_ivp

from cosim import geo
from cosim.rng import Source, generator

LAT0, LON0, H0 = np.radians(52.25), np.radians(10.40), 600.0


@dataclass(frozen=True)
class SyntheticTruth:
    """Same fields as ``cosim.flight``'s Truth: samples at ``t_s (T,)``, increments row k over
    ``(t_{k-1}, t_k]`` (row 0 zero)."""

    t_s: np.ndarray
    lat_rad: np.ndarray
    lon_rad: np.ndarray
    h_m: np.ndarray
    v_n_mps: np.ndarray
    q_nb: np.ndarray
    dtheta_b_rad: np.ndarray
    dv_b_mps: np.ndarray


@dataclass(frozen=True)
class Profile:
    """Analytic flight: speed ``V = V0 − decel·t``, track ``χ = χ0 + A_χ sin(2πt/60 s)``, path
    angle ``γ = −3° + A_γ sin(2πt/40 s)``, coordinated roll ``atan(V χ̇ / g)``, pitch ``γ + 3°``."""

    speed0_mps: float = 75.0
    decel_mps2: float = 0.05
    track_amp_rad: float = 0.5
    gamma_amp_rad: float = float(np.radians(1.0))

    def speed(self, t):
        return self.speed0_mps - self.decel_mps2 * t

    def chi(self, t):  # track angle
        return np.radians(250.0) + self.track_amp_rad * np.sin(2 * np.pi * t / 60.0)

    def gamma(self, t):  # flight path angle
        return np.radians(-3.0) + self.gamma_amp_rad * np.sin(2 * np.pi * t / 40.0)

    def velocity(self, t):
        V, c, g = self.speed(t), self.chi(t), self.gamma(t)
        return np.stack([V * np.cos(g) * np.cos(c), V * np.cos(g) * np.sin(c), -V * np.sin(g)], -1)

    def euler(self, t):
        chi_dot = self.track_amp_rad * 2 * np.pi / 60.0 * np.cos(2 * np.pi * t / 60.0)
        roll = np.arctan(self.speed(t) * chi_dot / 9.81)
        pitch = self.gamma(t) + np.radians(3.0)
        return np.stack([roll, pitch, self.chi(t)], -1)


S_TURNS = Profile()  # decelerating descent with S-turns (banked up to ~20°)
STRAIGHT = Profile(speed0_mps=70.0, decel_mps2=0.0, track_amp_rad=0.0, gamma_amp_rad=0.0)


def _d(fun, t, h=1e-3):
    """Five-point central derivative of an analytic function (error ~h⁴ f⁽⁵⁾ ≈ 1e-13)."""
    return (fun(t - 2 * h) - 8 * fun(t - h) + 8 * fun(t + h) - fun(t + 2 * h)) / (12 * h)


def _position_solution(profile, duration_s):
    def rhs(t, y):
        v = profile.velocity(np.array(t))
        R_N, R_E = geo.radii_of_curvature(y[0])
        return [v[0] / (R_N + y[2]), v[1] / ((R_E + y[2]) * np.cos(y[0])), -v[2]]

    return solve_ivp(
        rhs,
        (0.0, duration_s + 1.0),
        [LAT0, LON0, H0],
        method="DOP853",
        rtol=1e-13,
        atol=[1e-15, 1e-15, 1e-9],
        dense_output=True,
    ).sol


def _kinematics(profile, sol, t):
    """Specific force f_b and inertial rate w_ib_b at times t (any shape), from the truth."""
    lat, _, h = sol(t.ravel())
    v = profile.velocity(t.ravel())
    e = profile.euler(t.ravel())
    e_dot = _d(profile.euler, t.ravel())
    C_nb = geo.euler_to_dcm(e[:, 0], e[:, 1], e[:, 2])
    w_ie, w_en = geo.earth_rate_n(lat), geo.transport_rate_n(lat, h, v)
    a_n = _d(profile.velocity, t.ravel())
    f_n = a_n - geo.gravity_n(lat, h) + np.cross(2 * w_ie + w_en, v)  # Groves eq. 5.54
    r, p = e[:, 0], e[:, 1]
    rd, pd, yd = e_dot[:, 0], e_dot[:, 1], e_dot[:, 2]
    w_nb_b = np.stack(
        [
            rd - yd * np.sin(p),
            pd * np.cos(r) + yd * np.sin(r) * np.cos(p),
            -pd * np.sin(r) + yd * np.cos(r) * np.cos(p),
        ],
        -1,
    )
    C_bn = np.swapaxes(C_nb, -1, -2)
    f_b = np.einsum("tij,tj->ti", C_bn, f_n)
    w_ib_b = w_nb_b + np.einsum("tij,tj->ti", C_bn, w_ie + w_en)
    return f_b.reshape(*t.shape, 3), w_ib_b.reshape(*t.shape, 3)


def synthetic_truth(
    duration_s: float = 120.0, rate_hz: float = 100.0, profile: Profile = S_TURNS
) -> SyntheticTruth:
    """The synthetic flight ``profile`` sampled at ``rate_hz`` with exact increments."""
    n = int(round(duration_s * rate_hz))
    t = np.arange(n + 1) / rate_hz
    sol = _position_solution(profile, duration_s)
    x, w = np.polynomial.legendre.leggauss(5)
    dt = 1.0 / rate_hz
    nodes = t[:-1, None] + 0.5 * dt * (x + 1.0)  # (n, 5)
    f_b, w_ib = _kinematics(profile, sol, nodes)
    dv = 0.5 * dt * np.einsum("q,tqi->ti", w, f_b)
    dth = 0.5 * dt * np.einsum("q,tqi->ti", w, w_ib)
    zero = np.zeros((1, 3))
    lat, lon, h = sol(t)
    e = profile.euler(t)
    return SyntheticTruth(
        t,
        lat,
        lon,
        h,
        profile.velocity(t),
        geo.euler_to_quat(e[:, 0], e[:, 1], e[:, 2]),
        np.vstack([zero, dth]),
        np.vstack([zero, dv]),
    )


def ned_error(lat, lon, h, lat_t, lon_t, h_t):
    """Estimate − truth in NED metres (curvilinear, exact to ~1e-9 m for metre errors)."""
    R_N, R_E = geo.radii_of_curvature(lat_t)
    return np.stack(
        [(lat - lat_t) * (R_N + h_t), (lon - lon_t) * (R_E + h_t) * np.cos(lat_t), -(h - h_t)], -1
    )


def attitude_error(q_est, q_true):
    """ψ with ``Ĉ = (I + [ψ×]) C``: the rotation vector of ``Ĉ Cᵀ`` (small angles)."""
    D = geo.quat_to_dcm(q_est) @ np.swapaxes(geo.quat_to_dcm(q_true), -1, -2)
    return 0.5 * np.stack(
        [D[..., 2, 1] - D[..., 1, 2], D[..., 0, 2] - D[..., 2, 0], D[..., 1, 0] - D[..., 0, 1]], -1
    )


def antenna_fix(truth_lat, truth_lon, truth_h, q_nb, lever_b_m, cov_ned_m2, rng_normals):
    """GBAS-like fix of the antenna: truth + C_nb l + Gaussian error with ``cov_ned_m2``.

    ``rng_normals (R, 3)`` standard normals; returns (lat, lon, h) of shape (R,).
    """
    l_n = np.einsum("...ij,j->...i", geo.quat_to_dcm(q_nb), lever_b_m)
    e = rng_normals @ np.linalg.cholesky(cov_ned_m2).T
    d = l_n + e
    R_N, R_E = geo.radii_of_curvature(truth_lat)
    return (
        truth_lat + d[..., 0] / (R_N + truth_h),
        truth_lon + d[..., 1] / ((R_E + truth_h) * np.cos(truth_lat)),
        truth_h - d[..., 2],
    )


# --- the navigator flown on a truth with the real IMU array and fusion ----------------------

COV_NED_M2 = np.diag([0.6, 0.6, 1.2]) ** 2  # a GBAS-like fix: σ_lat ≈ 0.6 m, σ_vert ≈ 1.2 m


@dataclass
class NavRecord:
    """Per-epoch records of one navigator batch: ``t_s (E,)``, ``err (R, E, 6)`` position and
    velocity estimate − truth (NED), ``sigma (R, E, 6)``, ``nees (R, E)`` of those 6 states,
    ``P (E, 15, 15)`` the full covariance of the first run, ``att_err (R, E, 3)`` the attitude
    error ψ (rad) and ``att_sigma (R, E, 3)`` its filter sigma, ``bias_est (R, E, 6)`` the
    accelerometer then gyro bias estimate, ``bias_true (R, E, 6)`` the fused truth (body; the
    mean of aligned IMUs) and ``bias_sigma (R, E, 6)`` the estimate's filter sigma, ``ant_err (R, E, 3)`` the antenna's position
    error (NED, exact lever-arm rotation) and ``ant_cov (R, E, 3, 3)``
    ``Navigator.antenna_covariance_ned_m2``."""

    t_s: np.ndarray
    err: np.ndarray
    sigma: np.ndarray
    nees: np.ndarray
    P: np.ndarray
    nav: object
    att_err: np.ndarray
    att_sigma: np.ndarray
    bias_est: np.ndarray
    bias_true: np.ndarray
    bias_sigma: np.ndarray
    ant_err: np.ndarray
    ant_cov: np.ndarray
    imu: object = None


def fly_navigator(
    truth,
    runs,
    imu_count,
    *,
    seed=2010,
    k0=0,
    duration_s=60.0,
    outage_s=None,
    init_errors=True,
    cov_ned_m2=COV_NED_M2,
    block=10,
    fix_every=5,
    fix_tau_s=100.0,
    filter_fix_tau_s=None,
    scenario=None,
    antenna_b_m=None,
    params_hook=None,
):
    """Navigator of ``runs`` on ``truth``: K aligned IMUs (``cosim.sensors.imu.ImuArray``, the
    paper's Table I), averaged by ``cosim.nav.fusion``, fixes of the antenna every ``fix_every``
    blocks of ``block`` IMU steps except in ``outage_s = (start, end)``; errors recorded per block.
    The fix errors are Gauss–Markov with correlation time ``fix_tau_s`` (0: white) and stationary
    covariance ``cov_ned_m2``, like the GBAS emulator's; the filter assumes ``filter_fix_tau_s``
    (the scenario's ``[navigator] fix_error_tau_s`` if None). ``scenario`` (default: the
    default scenario) gives the IMU errors, the lever arm and the navigator settings;
    ``antenna_b_m`` overrides the lever arm, ``params_hook(params) -> params`` the navigator's
    parameters.
    """
    from cosim.installation import structural_to_body_m
    from cosim.nav.fusion import fuse, fused_error_model
    from cosim.nav.navigator import Navigator
    from cosim.nav.params import NavigatorParams, initial_state_from_truth
    from cosim.nav.strapdown import NavState
    from cosim.scenario import default_scenario
    from cosim.sensors.imu import ImuArray, ImuErrorModel

    sc = default_scenario() if scenario is None else scenario
    runs = np.asarray(runs)
    C_sb = np.tile(np.eye(3), (imu_count, 1, 1))
    model = ImuErrorModel.from_config(sc.imu)
    imu = ImuArray(model, C_sb, sc.imu.rate_hz, seed, runs)
    cg = getattr(truth, "cg_structural_m", None)  # a JSBSim truth has the CG; a synthetic not
    if antenna_b_m is None:
        antenna_b_m = (
            np.array([5.0, 0.0, -2.5])  # 5 m ahead of and 2.5 m above the CG
            if cg is None
            else structural_to_body_m(sc.aircraft.resolved.gnss_antenna.structural_m, cg[k0])
        )
    params = NavigatorParams.from_scenario(
        sc, fused_error_model(model, C_sb), antenna_b_m=antenna_b_m
    )
    if filter_fix_tau_s is not None:
        params = replace(params, fix_error_tau_s=float(filter_fix_tau_s))
    if params_hook is not None:
        params = params_hook(params)
    args = (truth.lat_rad[k0], truth.lon_rad[k0], truth.h_m[k0], truth.v_n_mps[k0], truth.q_nb[k0])
    state, P0 = initial_state_from_truth(*args, runs, seed, params.initial)
    if not init_errors:
        state = NavState.from_arrays(*(np.broadcast_to(a, (runs.size, *np.shape(a))) for a in args))
    nav = Navigator(params, state, P0, float(truth.t_s[k0]), runs=runs)
    n_blocks = int(round(duration_s * sc.imu.rate_hz / block))
    fix_noise = _unit_gauss_markov(seed, runs, n_blocks, block / sc.imu.rate_hz, fix_tau_s)
    dt = 1.0 / sc.imu.rate_hz
    E = n_blocks + 1
    rec = NavRecord(
        np.empty(E),
        np.empty((runs.size, E, 6)),
        np.empty((runs.size, E, 6)),
        np.empty((runs.size, E)),
        np.empty((E, 15, 15)),
        nav,
        np.empty((runs.size, E, 3)),
        np.empty((runs.size, E, 3)),
        np.empty((runs.size, E, 6)),
        np.empty((runs.size, E, 6)),
        np.empty((runs.size, E, 6)),
        np.empty((runs.size, E, 3)),
        np.empty((runs.size, E, 3, 3)),
        imu,
    )
    _record(rec, 0, nav, truth, k0)
    for b in range(n_blocks):
        k = k0 + b * block
        s = imu.sample(
            truth.dtheta_b_rad[k + 1 : k + 1 + block],
            truth.dv_b_mps[k + 1 : k + 1 + block],
            truth.t_s[k + 1 : k + 1 + block],
        )
        nav.propagate(*fuse(s.dtheta_s_rad, s.dv_s_mps, C_sb), dt)
        k += block
        t = truth.t_s[k]
        in_outage = outage_s is not None and outage_s[0] < t <= outage_s[1] + 1e-9
        if (b + 1) % fix_every == 0 and not in_outage:
            fix = antenna_fix(
                truth.lat_rad[k],
                truth.lon_rad[k],
                truth.h_m[k],
                truth.q_nb[k],
                params.lever_arm_b_m,
                cov_ned_m2,
                fix_noise[b],
            )
            nav.update(*fix, cov_ned_m2, np.ones(runs.size, dtype=bool))
        _record(rec, b + 1, nav, truth, k)
    return rec


def _unit_gauss_markov(seed, runs, n, dt_s, tau_s):
    """(n, R, 3) unit-variance GM sequences (stationary start; white for τ = 0), run r from
    ``generator(seed, r, Source.GBAS)``."""
    w = np.stack([generator(seed, int(r), Source.GBAS).standard_normal((n, 3)) for r in runs], 1)
    phi = np.exp(-dt_s / tau_s) if tau_s > 0 else 0.0
    out = np.empty_like(w)
    out[0] = w[0]
    for k in range(1, n):
        out[k] = phi * out[k - 1] + np.sqrt(1.0 - phi**2) * w[k]
    return out


def _record(rec, e, nav, truth, k):
    s = nav.state
    rec.t_s[e] = truth.t_s[k]
    dp = ned_error(s.lat_rad, s.lon_rad, s.h_m, truth.lat_rad[k], truth.lon_rad[k], truth.h_m[k])
    x = np.concatenate([dp, s.v_n_mps - truth.v_n_mps[k]], axis=1)
    rec.P[e] = nav.P[0]
    P = nav.P[:, :6, :6]
    rec.err[:, e] = x
    rec.sigma[:, e] = np.sqrt(np.diagonal(P, axis1=1, axis2=2))
    rec.nees[:, e] = np.einsum("ri,ri->r", x, np.linalg.solve(P, x[..., None])[..., 0])
    rec.att_err[:, e] = attitude_error(s.q_nb, truth.q_nb[k])
    rec.att_sigma[:, e] = np.sqrt(np.diagonal(nav.P, axis1=1, axis2=2)[:, 6:9])
    b = rec.imu.bias_s.mean(axis=1)  # aligned IMUs: the fused bias is their mean
    rec.bias_est[:, e, :3], rec.bias_est[:, e, 3:] = nav.bias_accel_mps2, nav.bias_gyro_radps
    rec.bias_true[:, e, :3], rec.bias_true[:, e, 3:] = b[:, 3:], b[:, :3]
    rec.bias_sigma[:, e] = np.sqrt(np.diagonal(nav.P, axis1=1, axis2=2)[:, 9:15])
    l_n = nav.lever_arm_n_m  # Ĉ l_b; the true one is C l_b = C Ĉᵀ l̂_n
    C_true_est = geo.quat_to_dcm(truth.q_nb[k]) @ np.swapaxes(geo.quat_to_dcm(s.q_nb), 1, 2)
    rec.ant_err[:, e] = dp + l_n - (C_true_est @ l_n[..., None])[..., 0]
    rec.ant_cov[:, e] = nav.antenna_covariance_ned_m2


def error_transition(truth, k0, k1, per=10, tau_a_s=100.0, tau_g_s=300.0):
    """Φ (15, 15) of the error state from sample k0 to k1 along the truth (ekf functions, F at
    each segment's middle, f_n from the truth increments)."""
    from cosim.nav import ekf

    Phi = np.eye(15)
    dt = truth.t_s[1] - truth.t_s[0]
    for k in range(k0, k1, per):
        m = k + per // 2
        C = geo.quat_to_dcm(truth.q_nb[m])
        f_n = C @ truth.dv_b_mps[k + 1 : k + 1 + per].sum(axis=0) / (per * dt)
        F, G = ekf.error_dynamics(
            truth.lat_rad[m : m + 1],
            truth.h_m[m : m + 1],
            truth.v_n_mps[m : m + 1],
            C[None],
            f_n[None],
            np.full(3, tau_a_s),
            np.full(3, tau_g_s),
        )
        Phi = ekf.discretize(F, G, np.zeros((12, 12)), per * dt)[0][0] @ Phi
    return Phi


# --- the strapdown alone (tests of cosim.nav.strapdown) -------------------------------------


def _as_increments(x, n_runs, name):
    a = np.ascontiguousarray(x, dtype=np.float64)
    if a.ndim != 3 or a.shape[0] != n_runs or a.shape[2] != 3:
        raise ValueError(f"{name} must have shape (R={n_runs}, T, 3), got {a.shape}")
    return a


def mechanize(state, dtheta_b_rad, dv_b_mps, dt_s, dtheta_prev_b_rad=None, dv_prev_b_mps=None):
    """Integrate ``T`` IMU intervals for ``R`` runs with the navigator's strapdown kernel
    (``cosim.nav._kernels.strapdown.mechanize_in_place``; paper eq. (3), Groves ch. 5).

    Parameters
    ----------
    state : navigation state at the start, ``R`` runs.
    dtheta_b_rad : (R, T, 3) attitude increments ``∫ w_ib^b dt`` per interval, body axes, rad.
    dv_b_mps : (R, T, 3) velocity increments ``∫ f^b dt`` per interval, body axes, m/s.
    dt_s : IMU interval, s.
    dtheta_prev_b_rad, dv_prev_b_mps : (R, 3) the increments of the interval before the first,
        for the coning and sculling corrections; zero (a start from rest of the algorithm) if None.

    Returns
    -------
    NavState
        The state after the ``T`` intervals (a new object; the input is not changed).
    """
    from cosim.nav._kernels.strapdown import mechanize_in_place
    from cosim.nav.strapdown import NavState

    n_runs = state.runs
    dth = _as_increments(dtheta_b_rad, n_runs, "dtheta_b_rad")
    dv = _as_increments(dv_b_mps, n_runs, "dv_b_mps")
    if dth.shape != dv.shape:
        raise ValueError(f"dtheta_b_rad {dth.shape} and dv_b_mps {dv.shape} differ in shape")
    prev_th = (
        np.zeros((n_runs, 3)) if dtheta_prev_b_rad is None else np.array(dtheta_prev_b_rad, float)
    )
    prev_v = np.zeros((n_runs, 3)) if dv_prev_b_mps is None else np.array(dv_prev_b_mps, float)
    lat, lon, h = state.lat_rad.copy(), state.lon_rad.copy(), state.h_m.copy()
    v, q = state.v_n_mps.copy(), state.q_nb.copy()
    mechanize_in_place(
        lat, lon, h, v, q, dth, dv, prev_th, prev_v, float(dt_s), np.zeros((n_runs, 3))
    )
    return NavState(lat, lon, h, v, q)
