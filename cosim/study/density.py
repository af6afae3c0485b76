"""The Kolmogorov forward equation study of the paper (section III.A, eq. 7–15, Fig. 1–2).

The accelerometer bias b1 is the Itô diffusion of eq. (7), ``db1 = −b1/τ dt + σ dB``; its
density obeys the Kolmogorov forward (Fokker–Planck) equation (eq. 9–10)::

    ∂p/∂t = ∂/∂b (b p / τ) + ½ σ² ∂²p/∂b²,    p(0, b) = f(b)                        (eq. 9–10)

solved here by finite volumes (zero-flux walls, central fluxes: the columns of the operator sum to
zero, so probability is conserved to rounding) and Crank–Nicolson in time with two implicit-Euler
half steps at the start (Rannacher), factorised once with ``scipy.sparse.linalg.splu``.

The altitude error ``h`` (``dv = b dt``, ``dh = v dt``, v(0) = h(0) = 0, eq. 11) is read off the
joint density of (b1, v, h) by an exact reduction: the dynamics are linear with additive noise,
so ``p(t, x) = ∫ f(b0) N(x; Φ(t)[b0, 0, 0], Q(t)) db0`` for any initial density f, with Φ, Q
the transition matrix and the Lyapunov (Van Loan) covariance of
:func:`cosim.nav.integrity.gm_chain_moments`. Its h-marginal is a 1-D integral over f, evaluated
as exact cell masses (normal CDF differences); convolving with the GBAS error density
N(0, σ_vert²) (section III.B) adds σ_vert² to the kernel variance. The b-marginal of the same
formula is what the finite-volume KFE must reproduce (a test).

K averaged accelerometers (eq. 12–15): the averaged bias is again eq. (7) with the diffusion
coefficient divided by K and the initial density the law of the mean of K initial biases.

Two readings of σ_b1 (the paper is ambiguous; docs/density.md), the ``convention`` flag:
``"diffusion"`` — eq. (7) as printed (the default for Fig. 1–2): σ_b1 multiplies dB (driving PSD σ²; stationary std σ·√(τ/2));
``"stationary"`` — σ_b1 is the stationary std (driving PSD 2σ²/τ, as the IMU model and the
scenario use it). The diffusion amplitude of the second is that of the first times √(2/τ).

Reference: Grosch, Belabbas & Meurer (NAVITEC 2010) section III and Fig. 1–2.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse
import scipy.sparse.linalg
from numpy.typing import ArrayLike, NDArray
from scipy.special import ndtr, ndtri

from cosim.authorities import (
    K_FFMD,
    PAPER_FIG1_B1_0_SIGMA_MPS2,
    PAPER_FIG1_T_S,
    PAPER_TABLE_I,
    PAPER_TEXT_ACCEL_GM_SIGMA_MG,
)
from cosim.errors import InputError
from cosim.nav.integrity import gm_chain_moments
from cosim.sensors.imu_model import G0_MPS2

Array = NDArray[np.float64]

CONVENTIONS = ("diffusion", "stationary")
# longest coast [s]: 10 min, the longest free-inertial outage of a campaign. The Van Loan moments
# of the bias-velocity-height chain cancel catastrophically for t ≫ τ (measured with τ = 100 s:
# σ_h smooth up to 1000 s, a negative variance (NaN σ_h) at 2000 s, VPL 4e12 m at 3600 s)
MAX_T_S = 600.0
PAPER_SIGMA_B1_MPS2 = PAPER_TEXT_ACCEL_GM_SIGMA_MG * 1e-3 * G0_MPS2  # 1.2 mg (Fig. 1-2)
PAPER_TAU_S = PAPER_TABLE_I.accel_gm_tau_s
PAPER_B1_0_SIGMA_MPS2 = PAPER_FIG1_B1_0_SIGMA_MPS2  # initial b1 ~ N(0, (1e-3 m/s²)²)
PAPER_KFE_T_S = PAPER_FIG1_T_S  # Fig. 1 integration time
K_FFMD_M3 = K_FFMD[3]  # CAT I, M = 3 reference receivers
# median σ_vert of the default scenario's GBAS fixes (GAD B, AAD B, M = 3, MOPS 24 sats, EDVE),
# to two decimals; tests/foundation/test_authorities.py recomputes it with the emulator
GBAS_SIGMA_VERT_M = 0.52
OVERBOUND_P_MIN = 1e-7  # tails below this are not used to fit the overbound
# ... nor above this: near the median the ratio below is 0/0 and rounding decides it
OVERBOUND_P_MAX = 0.4
OVERBOUND_GRID_X = 2001  # points of the altitude grid over ±(|bias| + 10 σ)
OVERBOUND_GRID_MARGIN = 1.0 + 1e-4  # σ between grid points differs by O(Δx²) ≈ 1e-5 relative


def diffusion_sigma(sigma_b1_mps2: float, tau_s: float, convention: str) -> float:
    """The amplitude σ_d [m/s²/√s] that multiplies dB in eq. (7) under ``convention``."""
    if convention not in CONVENTIONS:
        raise InputError(f"density convention = {convention!r}: allowed {', '.join(CONVENTIONS)}")
    return sigma_b1_mps2 if convention == "diffusion" else sigma_b1_mps2 * np.sqrt(2.0 / tau_s)


# --- the Kolmogorov forward equation of b1 (eq. 9–10) -------------------------------------------


def kfe_operator(edges: Array, tau_s: float, sigma_d: float) -> scipy.sparse.csc_matrix:
    """Finite-volume matrix ``A (N, N)`` with ``dp/dt = A p`` for cell-average densities p.

    Face flux ``J = −(b/τ) p − ½σ_d² ∂p/∂b`` (central), zero at the walls; ``dp_i/dt =
    −(J_i+½ − J_i−½)/Δb_i``. Column sums weighted by Δb vanish: mass is conserved.
    """
    width = np.diff(edges)
    centres = 0.5 * (edges[1:] + edges[:-1])
    b_face = edges[1:-1]
    h_face = np.diff(centres)
    half_d = 0.5 * sigma_d**2
    # J_f = a_l p_l + a_r p_r for the interior faces between cells l = f and r = f + 1
    a_l = -(b_face / tau_s) * 0.5 + half_d / h_face
    a_r = -(b_face / tau_s) * 0.5 - half_d / h_face
    n = width.size
    f = np.arange(n - 1)
    rows = np.concatenate((f, f, f + 1, f + 1))
    cols = np.concatenate((f, f + 1, f, f + 1))
    vals = np.concatenate(
        (-a_l / width[f], -a_r / width[f], a_l / width[f + 1], a_r / width[f + 1])
    )
    return scipy.sparse.csc_matrix((vals, (rows, cols)), shape=(n, n))


def gaussian_cell_density(edges: Array, mean: float, std: float) -> Array:
    """Cell averages of the N(mean, std²) density on the cells between ``edges`` (N+1,)."""
    return np.diff(ndtr((edges - mean) / std)) / np.diff(edges)


def solve_kfe(
    edges: Array, p0: Array, tau_s: float, sigma_d: float, t_s: ArrayLike, dt_s: float = 5e-3
) -> Array:
    """Integrate eq. (9) from ``p0`` (cell averages, (N,)) to the times ``t_s`` (M,) ≥ 0.

    Crank–Nicolson with a Rannacher start (two implicit-Euler half steps); returns ``p (M, N)``.
    """
    t_out = np.asarray(t_s, dtype=np.float64)
    a = kfe_operator(edges, tau_s, sigma_d)
    eye = scipy.sparse.identity(a.shape[0], format="csc")
    lu = scipy.sparse.linalg.splu((eye - 0.5 * dt_s * a).tocsc())
    rhs = (eye + 0.5 * dt_s * a).tocsr()
    p, t, k = np.array(p0, dtype=np.float64), 0.0, 0
    out = np.empty((t_out.size, p.size))
    for i, target in enumerate(t_out):
        n_steps = int(round((target - t) / dt_s))
        for _ in range(n_steps):
            p = lu.solve(lu.solve(p)) if k == 0 else lu.solve(rhs @ p)  # IE ½-steps, then CN
            k += 1
        t += n_steps * dt_s
        out[i] = p
    return out


def kfe_b1_density(
    t_s: ArrayLike,
    tau_s: float,
    sigma_d: float,
    b0_sigma_mps2: float,
    b0_mean_mps2: float = 0.0,
    cells_per_sigma0: float = 12.0,
    dt_s: float = 5e-3,
) -> tuple[Array, Array]:
    """Fig. 1: the KFE density of b1 from N(b0_mean, b0_sigma²) at ``t_s`` (M,).

    The grid spans ±10 of the largest std reached (Lyapunov: σ0²e^(−2t/τ) + ½σ_d²τ(1 − e^(−2t/τ)))
    around the initial mean and resolves σ0 with ``cells_per_sigma0`` cells.
    Returns ``(edges (N+1,), p (M, N))`` cell-average densities [1/(m/s²)].
    """
    t_max = float(np.max(t_s))
    decay = np.exp(-2.0 * t_max / tau_s)
    std_max = max(
        b0_sigma_mps2, np.sqrt(b0_sigma_mps2**2 * decay + 0.5 * sigma_d**2 * tau_s * (1 - decay))
    )
    half = 10.0 * std_max + abs(b0_mean_mps2)
    n = int(min(200_000, np.ceil(2.0 * half * cells_per_sigma0 / b0_sigma_mps2)))
    edges = np.linspace(-half, half, n + 1)
    p0 = gaussian_cell_density(edges, b0_mean_mps2, b0_sigma_mps2)
    return edges, solve_kfe(edges, p0, tau_s, sigma_d, t_s, dt_s)


# --- the altitude error density (exact reduction of the joint (b1, v, h) density) ---------------


@dataclass(frozen=True)
class AltitudeKernel:
    """At time t: ``h | b0 ~ N(gain_m_per_mps2·b0, var_m2)``, the exact h-marginal kernel."""

    gain_m_per_mps2: float
    var_m2: float


def altitude_kernel(
    t_s: float, tau_s: float, sigma_d: float, sigma_gbas_m: float = 0.0
) -> AltitudeKernel:
    """Kernel of h(t) given b1(0): Φ_hb(t) and Q_hh(t) (+ σ_gbas², the GBAS convolution)."""
    mean, cov = gm_chain_moments([t_s], tau_s, sigma_d**2, 0.0, [1.0, 0.0, 0.0], np.zeros((3, 3)))
    return AltitudeKernel(float(mean[0, 2]), float(cov[0, 2, 2]) + sigma_gbas_m**2)


def altitude_tails(
    x_m: ArrayLike, b0_nodes: Array, b0_weights: Array, kernel: AltitudeKernel
) -> tuple[Array, Array]:
    """``(P(h ≤ x), P(h > x))`` for the initial b1 given as quadrature ``nodes (J,)`` and
    ``weights (J,)`` (each tail summed from its own side, so both are accurate far out)."""
    x = np.asarray(x_m, dtype=np.float64)[..., None]
    mu = kernel.gain_m_per_mps2 * b0_nodes
    if kernel.var_m2 == 0.0:  # a Dirac kernel (t = 0, no GBAS)
        below = (x >= mu).astype(np.float64)
        return np.sum(b0_weights * below, axis=-1), np.sum(b0_weights * (1.0 - below), axis=-1)
    z = (x - mu) / np.sqrt(kernel.var_m2)
    return np.sum(b0_weights * ndtr(z), axis=-1), np.sum(b0_weights * ndtr(-z), axis=-1)


def gaussian_overbound(
    x_m: Array,
    left_tail: Array,
    right_tail: Array,
    bias_m: float = 0.0,
    p_min: float = OVERBOUND_P_MIN,
) -> float:
    """Smallest σ with both tails of a density under those of N(±|bias|, σ²) (CDF overbound).

    Left: F(x) ≤ Φ((x + |b|)/σ) for x < −|b|; right: 1 − F(x) ≤ Φ((|b| − x)/σ) for x > |b|; on
    the points ``x_m`` whose tail mass is in [p_min, OVERBOUND_P_MAX]. Each gives
    σ ≥ (|x| − |b|)/(−Φ⁻¹(tail)).
    The grid maximum is raised by ``OVERBOUND_GRID_MARGIN`` to cover the points in between.
    """
    b = abs(bias_m)
    sig = 0.0
    for tail, dist in ((left_tail, -x_m - b), (right_tail, x_m - b)):
        use = (tail >= p_min) & (tail <= OVERBOUND_P_MAX) & (dist > 0)
        if use.any():
            sig = max(sig, float(np.max(dist[use] / -ndtri(tail[use]))))
    return sig * OVERBOUND_GRID_MARGIN


def vpl_ins(bias_m: ArrayLike, sigma_m: ArrayLike, k_ffmd: float) -> Array:
    """eq. (5) on a time grid: ``max_{t≤T}|b| + K_ffmd·max_{t≤T} σ`` for every T of the grid."""
    return np.maximum.accumulate(np.abs(bias_m)) + k_ffmd * np.maximum.accumulate(sigma_m)


# --- K averaged accelerometers (eq. 12–15) ------------------------------------------------------


# --- the study: σ(t), VPL_INS(T), figures --------------------------------------------------------


@dataclass(frozen=True)
class AveragedB1:
    """Initial density of the averaged b1 of K accelerometers as quadrature ``nodes``/``weights``
    (Gaussian: the mean of the K means, variance σ0²/K) and its diffusion amplitude σ_d/√K."""

    nodes_mps2: Array
    weights: Array
    mean_mps2: float
    sigma_d: float


def averaged_b1(
    count: int,
    sigma_d: float,
    b0_sigma_mps2: float,
    b0_means_mps2: ArrayLike | None = None,
    n_nodes: int = 201,
) -> AveragedB1:
    """The averaged initial bias of ``count`` independent accelerometers (eq. 12–15)."""
    means = (
        np.zeros(count) if b0_means_mps2 is None else np.asarray(b0_means_mps2, dtype=np.float64)
    )
    if means.shape != (count,):
        raise InputError(f"b1_0_means_mps2 needs {count} values, one per accelerometer")
    m, s = float(means.mean()), b0_sigma_mps2 / np.sqrt(count)
    if s == 0.0:
        return AveragedB1(np.array([m]), np.array([1.0]), m, sigma_d / np.sqrt(count))
    edges = m + s * np.linspace(-9.0, 9.0, n_nodes + 1)
    w = np.diff(ndtr((edges - m) / s))
    return AveragedB1(0.5 * (edges[1:] + edges[:-1]), w / w.sum(), m, sigma_d / np.sqrt(count))


def altitude_overbound(
    t_s: float, b1: AveragedB1, tau_s: float, sigma_gbas_m: float = 0.0
) -> tuple[float, float]:
    """``(|bias| [m], overbound σ [m])`` of the altitude error at ``t_s`` (GBAS-convolved)."""
    kern = altitude_kernel(t_s, tau_s, b1.sigma_d, sigma_gbas_m)
    bias = abs(kern.gain_m_per_mps2 * b1.mean_mps2)
    spread = np.sqrt(np.sum(b1.weights * (b1.nodes_mps2 - b1.mean_mps2) ** 2))
    std = np.hypot(kern.gain_m_per_mps2 * spread, np.sqrt(kern.var_m2))
    if std == 0.0:
        return bias, 0.0
    x = np.linspace(-(bias + 10.0 * std), bias + 10.0 * std, OVERBOUND_GRID_X)
    left, right = altitude_tails(x, b1.nodes_mps2, b1.weights, kern)
    return bias, gaussian_overbound(x, left, right, bias)


def run_density_study(
    T_s: Sequence[float] = (1, 5, 10, 15, 20, 25, 30),
    imu_counts: Sequence[int] = (1, 3),
    convention: str = "diffusion",
    out_dir: Path | None = None,
    *,
    sigma_b1_mps2: float = PAPER_SIGMA_B1_MPS2,
    tau_s: float = PAPER_TAU_S,
    b1_0_sigma_mps2: float = PAPER_B1_0_SIGMA_MPS2,
    sigma_gbas_vert_m: float = GBAS_SIGMA_VERT_M,
    k_ffmd: float = K_FFMD_M3,
    grid_dt_s: float = 1.0,
) -> dict[str, Any]:
    """σ(t) and VPL_INS(T) of eq. (5) for K averaged accelerometers (paper section III).

    ``sigma_h_m[K]``: the Gaussian overbound σ of the INS altitude error at each T (Fig. 2, no
    GBAS); ``vpl_ins_m[K]``: eq. (5) with the GBAS-convolved density (σ_vert = ``sigma_gbas_vert_m``)
    and K_ffmd, maxima over a ``grid_dt_s`` grid of [0, T]. With ``out_dir`` the figures
    (Fig. 1, Fig. 2, VPL_INS(T)) and ``density.json`` are written there. Returns the docs/contracts.md
    ``cosim density --json`` object (K keys as strings) plus the parameters used.
    """
    t_req = np.asarray(T_s, dtype=np.float64)
    if t_req.size == 0 or not np.all(np.isfinite(t_req)) or t_req.min() <= 0:
        raise InputError(f"density T_s = {list(T_s)}: need positive times in seconds")
    if t_req.max() > MAX_T_S:
        raise InputError(
            f"--T-s {t_req.max():g}: allowed 0 < T ≤ {MAX_T_S:g} s (coasting through an outage; "
            f"the free-inertial moments lose their precision beyond ≈ 15 τ = {15 * tau_s:g} s)"
        )
    if out_dir is not None:
        from cosim.io import make_dirs

        make_dirs(Path(out_dir), "--out")  # before the work: a bad directory costs nothing
    if not imu_counts or min(imu_counts) < 1:
        raise InputError(f"density imu_counts = {list(imu_counts)}: need counts >= 1")
    sigma_d = diffusion_sigma(sigma_b1_mps2, tau_s, convention)
    grid = np.union1d(np.arange(0.0, t_req.max() + 0.5 * grid_dt_s, grid_dt_s), t_req)
    at_t = np.searchsorted(grid, t_req)
    sig_h, vpl, sig_tot = {}, {}, {}
    for k in imu_counts:
        b1 = averaged_b1(int(k), sigma_d, b1_0_sigma_mps2)
        ins = np.array([altitude_overbound(t, b1, tau_s)[1] for t in grid])
        tot = np.array([altitude_overbound(t, b1, tau_s, sigma_gbas_vert_m) for t in grid])
        v = vpl_ins(tot[:, 0], tot[:, 1], k_ffmd)  # eq. (5)
        sig_h[str(k)] = np.maximum.accumulate(ins)[at_t].tolist()
        sig_tot[str(k)] = np.maximum.accumulate(tot[:, 1])[at_t].tolist()
        vpl[str(k)] = v[at_t].tolist()
    result = {
        "T_s": t_req.tolist(),
        "sigma_h_m": sig_h,
        "vpl_ins_m": vpl,
        "convention": convention,
        "sigma_total_m": sig_tot,
        "k_ffmd": k_ffmd,
        "sigma_gbas_vert_m": sigma_gbas_vert_m,
        "sigma_b1_mg": sigma_b1_mps2 / G0_MPS2 * 1e3,
        "tau_s": tau_s,
        "b1_0_sigma_mps2": b1_0_sigma_mps2,
        "diffusion_sigma_mps2_rts": sigma_d,
        "stationary_over_diffusion": float(np.sqrt(2.0 / tau_s)),
    }
    if out_dir is not None:
        _write_outputs(Path(out_dir), result)
    return result


def format_density_summary(result: dict[str, Any]) -> str:
    """The human summary: VPL_INS(T) and σ(T) per K, and the convention used."""
    ks = list(result["vpl_ins_m"])
    head = "  T [s] " + "".join(f"  VPL K={k} [m]  σ_h K={k} [m]" for k in ks)
    rows = [
        f"  {t:5.1f} "
        + "".join(
            f"  {result['vpl_ins_m'][k][i]:12.2f}  {result['sigma_h_m'][k][i]:12.3f}" for k in ks
        )
        for i, t in enumerate(result["T_s"])
    ]
    ratio = result["stationary_over_diffusion"]
    if result["convention"] == "diffusion":
        reading = f"the diffusion amplitude of eq. (7) as printed (stationary std ×{1 / ratio:.2f})"
    else:
        reading = f"the stationary std (eq. (7) amplitude ×√(2/τ) = ×{ratio:.4f})"
    note = (
        f"σ_b1 = {result['sigma_b1_mg']:.2f} mg read as {reading}; τ = {result['tau_s']:g} s, "
        f"K_ffmd = {result['k_ffmd']}, GBAS σ_vert = {result['sigma_gbas_vert_m']} m"
    )
    return "\n".join(["Kolmogorov forward equation study — VPL_INS(T), eq. (5)", head, *rows, note])


def _write_outputs(out: Path, result: dict[str, Any]) -> None:
    """Fig. 1, Fig. 2, VPL_INS(T) as PNG and ``density.json`` into ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    tau, sd, s0 = result["tau_s"], result["diffusion_sigma_mps2_rts"], result["b1_0_sigma_mps2"]
    tag = (
        f"σ_b1 = {result['sigma_b1_mg']:.2f} mg, τ = {tau:g} s, convention {result['convention']!r}"
    )
    t1 = np.linspace(0.0, PAPER_KFE_T_S, 6)
    edges, p = kfe_b1_density(t1, tau, sd, s0)
    c = 0.5 * (edges[1:] + edges[:-1])
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for ti, pi in zip(t1[1:], p[1:], strict=True):
        ax.plot(c * 1e3, pi * 1e-3, label=f"t = {ti:g} s")
    ax.set(
        xlabel="b1 [mm/s²]",
        ylabel="density [1/(mm/s²)]",
        yscale="log",
        ylim=(1e-8, None),
        title=f"Fig. 1: density of b1 vs t (KFE, finite volume)\n{tag}",
    )
    ax.legend()
    fig.savefig(out / "fig1_b1_density.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    fig, axes = plt.subplots(
        1, len(result["sigma_h_m"]), figsize=(6 * len(result["sigma_h_m"]), 4.5), squeeze=False
    )
    for ax, k in zip(axes[0], result["sigma_h_m"], strict=True):
        b1 = averaged_b1(int(k), sd, s0)
        top = 0.0
        for t, sig in zip(result["T_s"], result["sigma_h_m"][k], strict=True):
            x = np.linspace(-6.0 * sig, 6.0 * sig, 401)  # each t on its own grid
            dens = np.diff(
                altitude_tails(x, b1.nodes_mps2, b1.weights, altitude_kernel(t, tau, b1.sigma_d))[0]
            )
            dens = dens / np.diff(x)
            top = max(top, float(dens.max()))
            ax.plot(0.5 * (x[1:] + x[:-1]), dens, label=f"t = {t:g} s")
        ax.set(
            xlabel="altitude error [m]",
            ylabel="density [1/m]",
            yscale="log",
            ylim=(1e-4, 2.0 * top),
            xlim=(-4.0 * max(result["sigma_h_m"][k]), 4.0 * max(result["sigma_h_m"][k])),
            title=f"Fig. 2: altitude error density (INS only), K = {k}\n{tag}",
        )
        ax.legend(fontsize=8)
    fig.savefig(out / "fig2_altitude_density.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for k, v in result["vpl_ins_m"].items():
        ax.plot(result["T_s"], v, "o-", label=f"VPL_INS, K = {k}")
    ax.axhline(10.0, color="r", lw=1, label="CAT I VAL at FASVAL = 10 m")
    ax.set(
        xlabel="coast time T [s]",
        ylabel="VPL_INS(T) [m]",
        yscale="log",
        title=f"VPL_INS(T), eq. (5), GBAS σ_vert = {result['sigma_gbas_vert_m']} m\n{tag}",
    )
    ax.legend()
    fig.savefig(out / "vpl_ins.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    (out / "density.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
