"""GBAS emulator: DO-253 error model, protection levels, time-correlated fixes and outages.

What an aircraft's GBAS receiver (GAST C) outputs along the flown approach at 2 Hz: a
differentially corrected position fix, the overbounding sigmas σ_vert / σ_lat and the protection
levels VPL / LPL (H0 and H1), and no fix during scheduled outages, with fewer than 4 satellites
(5 while the H1 level is formed), or when VPL > VAL or LPL > LAL.

- Geometry (same for every run, computed once per epoch set): satellites from the almanac,
  σ_i² = σ²_pr_gnd + σ²_tropo + σ²_pr_air + σ²_iono per satellite, the weighted least-squares
  projection S in the approach frame, and the H0 / H1 protection levels. The H1 B-values come from
  simulated reference-receiver errors (one ground-station realisation, shared by all runs, stream
  ``generator(seed, 0, Source.GBAS, 1)``).
- Fix errors (per run, stream ``generator(seed, run, Source.GBAS, 0)``): per satellite a
  first-order Gauss–Markov pseudorange error with correlation time ``error_tau_s`` (the 100 s
  carrier smoothing makes successive fixes correlated, so white noise per fix would be wrong) and
  a true standard deviation ``error_fraction × σ_i``, so the broadcast σ_i overbounds it. A rising
  satellite starts from a fresh stationary draw; a setting one drops out of S. The errors are
  projected through S into the approach frame and rotated to NED.
- Threats (``[[gbas.threats]]``, :mod:`cosim.sensors.threats`): ranging faults and ionospheric
  fronts enter each satellite's corrected pseudorange, reference-receiver faults one receiver's
  corrections (and so the B-values and VPL_H1), all before the projection S, so the fix error,
  the σ's and the protection levels stay one solution. Common to all runs (deterministic).

References: ICAO Annex 10 Vol. I App. B 3.6.5 (smoothing, tropo, error budget, protection
levels), 3.6.7.1.1.1 Table B-74 (GAD); Att. D 7.5 / RTCA DO-253 (AAD).
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from cosim import geo, timebase
from cosim.approach import Fas, approach_to_ned_matrix, cat1_alert_limits, deviations
from cosim.errors import InputError
from cosim.rng import Source, generator
from cosim.sensors.constellation import (
    Almanac,
    check_mask,
    constellation,
    elevation_azimuth,
    satellite_positions_ecef,
    visible,
)
from cosim.sensors.do253 import (
    AAD_COEFFICIENTS,
    GAD_COEFFICIENTS,
    K_FFMD,
    K_MD,
    MIN_SATS_H0,
    MIN_SATS_H1,
    approach_design_matrix,
    b_values_m,
    check_choice,
    projected_sigma_m,
    protection_levels_h0,
    protection_levels_h1,
    sigma2_h1_m2,
    sigma_iono_m,
    sigma_pr_air_m,
    sigma_pr_gnd_m,
    sigma_pr_gnd_rx_m,
    sigma_tropo_m,
    vertical_lateral_rows,
    weighted_projection,
)
from cosim.sensors.gauss_markov import unit_gauss_markov
from cosim.sensors.threats import Receiver, ThreatErrors, start_time_s, threat_errors

if TYPE_CHECKING:
    from cosim.scenario import Scenario

Array = NDArray[np.float64]


# --- outages, alert limits ---------------------------------------------------------------------


def outage_mask(
    t_s: ArrayLike, outages: Any, dist_to_ltp_m: ArrayLike, h_above_ltp_m: ArrayLike
) -> NDArray[np.bool_]:
    """Epochs inside a scheduled outage, ``start ≤ t < start + duration``, ``(T,)`` bool.

    Each outage has ``duration_s`` and one of ``start_s``, ``at_height_m`` (start at the first
    epoch at or below that height above the LTP) or ``at_distance_m`` (first epoch at or within
    that distance to go to the LTP).

    Raises
    ------
    InputError
        A height or distance the flight never reaches, or is already below where it starts (the
        outage would silently start at t = 0), or an outage found there that ends after the flight.
    """
    t = np.asarray(t_s, dtype=np.float64)
    out = np.zeros(t.shape, dtype=bool)
    for i, o in enumerate(outages):
        where = f"gbas.outages[{i}]"
        start = start_time_s(o, where, t, dist_to_ltp_m, h_above_ltp_m)
        if o.start_s is None and t.size and start + o.duration_s > t[-1] + 1e-9:
            raise InputError(
                f"{where}: the {o.duration_s:g} s outage from {start:g} s (where the flight reaches "
                f"it) ends after the flight ({t[-1]:g} s)"
            )
        out |= (t >= start) & (t < start + o.duration_s)
    return out


def alert_limits(
    fas: Fas, lat_rad: ArrayLike, lon_rad: ArrayLike, h_m: ArrayLike
) -> tuple[Array, Array]:
    """CAT I ``(val_m, lal_m)`` at the given positions (Annex 10 App. B Tables B-68/B-69, ``cat1_alert_limits``)."""
    dev = deviations(fas, lat_rad, lon_rad, h_m)
    return cat1_alert_limits(fas, dev.dist_to_ltp_m, dev.h_above_ltp_m)


# --- the emulator ------------------------------------------------------------------------------


@dataclass(frozen=True)
class GbasGeometry:
    """The GBAS solution geometry at T epochs over the N satellites ever visible in them.

    Per epoch ``(T,)``: ``t_s``; ``n_sats`` satellites used (0 in an outage); ``available`` (no
    outage, enough satellites, VPL ≤ VAL and LPL ≤ LAL); ``in_outage``; ``sigma_vert_m``,
    ``sigma_lat_m``; the protection levels ``vpl_h0_m … lpl_m``; ``val_m``, ``lal_m``; the truth
    antenna position ``lat_rad, lon_rad, h_m``. ``cov_ned_m2 (T, 3, 3)`` is the broadcast position error
    covariance ``(GᵀWG)⁻¹`` in NED. σ's, PLs and the covariance are NaN in outages and where no
    solution exists. Per satellite: ``prn (N,)``; ``visible``, ``el_rad``, ``az_rad``,
    ``sigma_pr_m`` (broadcast σ_i, NaN when not visible), ``s_vert``, ``s_lat`` ``(T, N)``;
    ``s_a (T, 3, N)`` the S rows x, y, up; ``C_na (3, 3)`` approach → NED; ``gpa_rad`` the
    glide path angle of the FAS. The threats: ``fault_pr_m (T, N)`` the error they put in each
    corrected pseudorange, ``fault_ned_m (T, 3)`` its projection through S (in every run's fix
    error; zero where there is no solution), ``threats`` the per-threat record.
    """

    t_s: Array
    n_sats: NDArray[np.int64]
    available: NDArray[np.bool_]
    in_outage: NDArray[np.bool_]
    sigma_vert_m: Array
    sigma_lat_m: Array
    vpl_h0_m: Array
    vpl_h1_m: Array
    lpl_h0_m: Array
    lpl_h1_m: Array
    vpl_m: Array
    lpl_m: Array
    val_m: Array
    lal_m: Array
    cov_ned_m2: Array
    lat_rad: Array
    lon_rad: Array
    h_m: Array
    prn: NDArray[np.int64]
    visible: NDArray[np.bool_]
    el_rad: Array
    az_rad: Array
    sigma_pr_m: Array
    s_a: Array
    s_vert: Array
    s_lat: Array
    C_na: Array
    gpa_rad: float
    fault_pr_m: Array
    fault_ned_m: Array
    threats: ThreatErrors


@dataclass(frozen=True)
class GbasEmulator:
    """A GBAS ground station + airborne receiver for one approach (``[gbas]`` of the scenario).

    Attributes are SI: ``mask_rad``, ``sigma_vig_mpm`` (m/m), ``smoothing_tau_s``, tropo
    ``sigma_n`` and ``scale_height_m``, GBAS reference point ``ref_lat_rad, ref_lon_rad,
    ref_h_m``, the true-error model ``error_fraction`` and ``error_tau_s``.
    """

    almanac: Almanac
    fas: Fas
    epoch_utc: datetime
    seed: int
    ref_lat_rad: float
    ref_lon_rad: float
    ref_h_m: float
    gad: str = "B"
    aad: str = "B"
    m_receivers: int = 3
    k_ffmd: float = K_FFMD[3]
    k_md: float = K_MD[3]
    mask_rad: float = np.deg2rad(5.0)
    rate_hz: float = 2.0
    sigma_vig_mpm: float = 4e-6
    smoothing_tau_s: float = 100.0
    sigma_n: float = 10.0
    scale_height_m: float = 8300.0
    error_fraction: float = 0.7
    error_tau_s: float = 100.0
    outages: tuple[Any, ...] = ()
    threats: tuple[Any, ...] = ()
    fixed_limits_m: tuple[float, float] | None = None  # (VAL, LAL); None: CAT I scaled

    def __post_init__(self) -> None:
        check_choice("gad", self.gad, GAD_COEFFICIENTS)
        check_choice("aad", self.aad, AAD_COEFFICIENTS)
        check_choice("reference_receivers", self.m_receivers, K_FFMD)
        check_mask(self.mask_rad)

    @classmethod
    def from_scenario(cls, scenario: Scenario, base_dir: Path | None = None) -> GbasEmulator:
        """From a validated scenario; a relative YUMA path is taken from ``base_dir``."""
        g = scenario.gbas
        m = g.reference_receivers
        return cls(
            almanac=constellation(g.constellation, base_dir),
            fas=Fas.from_config(scenario.approach),
            epoch_utc=scenario.scenario.epoch_utc,
            seed=scenario.scenario.seed,
            gad=g.gad,
            aad=g.aad,
            m_receivers=m,
            k_ffmd=g.k_ffmd if g.k_ffmd is not None else K_FFMD[m],
            k_md=g.k_md if g.k_md is not None else K_MD.get(m, np.nan),
            mask_rad=float(np.deg2rad(g.mask_deg)),
            rate_hz=g.update_rate_hz,
            sigma_vig_mpm=g.sigma_vig_mm_per_km * 1e-6,
            smoothing_tau_s=g.smoothing_time_s,
            sigma_n=g.tropo_sigma_refractivity,
            scale_height_m=g.tropo_scale_height_m,
            ref_lat_rad=float(np.deg2rad(g.reference_lat_deg)),
            ref_lon_rad=float(np.deg2rad(g.reference_lon_deg)),
            ref_h_m=g.reference_h_m,
            error_fraction=g.error_fraction,
            error_tau_s=g.error_tau_s,
            outages=tuple(g.outages),
            threats=tuple(g.threats),
            fixed_limits_m=(
                (scenario.integrity.val_m, scenario.integrity.lal_m)
                if scenario.integrity.alert_limits == "fixed"
                else None
            ),
        )

    @property
    def h1_active(self) -> bool:
        """The H1 (one faulty reference receiver) level exists only with M ≥ 2."""
        return self.m_receivers >= 2

    def _sigmas(self, el, lat, lon, h, v_n) -> tuple[Array, Array, Array]:
        """(σ_pr_gnd, σ_tropo² + σ_air² + σ_iono², per-receiver GAD term), all ``(T, N)``."""
        r_ref = geo.lla_to_ecef(self.ref_lat_rad, self.ref_lon_rad, self.ref_h_m)
        x_air = np.linalg.norm(geo.lla_to_ecef(lat, lon, h) - r_ref, axis=-1)[:, None]
        v_air = np.hypot(v_n[:, 0], v_n[:, 1])[:, None]
        gnd = sigma_pr_gnd_m(el, self.gad, self.m_receivers)
        other2 = (
            sigma_tropo_m(el, (h - self.ref_h_m)[:, None], self.sigma_n, self.scale_height_m) ** 2
            + sigma_pr_air_m(el, self.aad) ** 2
            + sigma_iono_m(el, x_air, v_air, self.sigma_vig_mpm, self.smoothing_tau_s) ** 2
        )
        return gnd, other2, sigma_pr_gnd_rx_m(el, self.gad)[0]

    def _phi(self, t_s: Array) -> Array:
        return np.exp(-np.diff(t_s) / self.error_tau_s)

    def _b_values(
        self, t_s: Array, vis: NDArray[np.bool_], rx_sigma_m: Array, rx_fault_m: Array
    ) -> Array:
        """B-values ``(T, N, M)`` from time-correlated reference-receiver errors (simulated)
        plus the receiver faults ``rx_fault_m (T, N, M)`` of the threats."""
        T, N = vis.shape
        w = generator(self.seed, 0, Source.GBAS, 1).standard_normal((1, T, N * self.m_receivers))
        rise = np.repeat(_rising(vis), self.m_receivers, axis=1)
        z = unit_gauss_markov(w, self._phi(t_s), rise)[0].reshape(T, N, self.m_receivers)
        return b_values_m(self.error_fraction * rx_sigma_m[..., None] * z + rx_fault_m)

    def _satellites(self, t, lat, lon, h) -> tuple[Array, Array, NDArray[np.bool_], NDArray, Array]:
        """``(el, az, visible)`` ``(T, N)``, PRNs ``(N,)`` and ECEF positions ``(T, N, 3)`` of
        the satellites ever visible."""
        r_sat = satellite_positions_ecef(self.almanac, timebase.gps_seconds(self.epoch_utc, t))
        el, az = elevation_azimuth(r_sat, lat, lon, h)
        vis = visible(el, self.mask_rad) & (self.almanac.health == 0)
        keep = vis.any(axis=0)
        return el[:, keep], az[:, keep], vis[:, keep], self.almanac.prn[keep], r_sat[:, keep]

    def _levels(self, t, vis, s_vert, s_lat, sigmas, rx_fault_m) -> dict[str, Array]:
        """σ_vert, σ_lat and the H0 / H1 protection levels ``(T,)`` (3.6.5.5.1)."""
        gnd, other2, rx = sigmas
        sigma = np.sqrt(gnd**2 + other2)
        lv = {
            "sigma_vert_m": projected_sigma_m(s_vert, sigma),
            "sigma_lat_m": projected_sigma_m(s_lat, sigma),
        }
        lv["vpl_h0_m"], lv["lpl_h0_m"] = protection_levels_h0(
            lv["sigma_vert_m"], lv["sigma_lat_m"], self.k_ffmd
        )
        if self.h1_active:
            s2_h1 = sigma2_h1_m2(gnd, other2, self.m_receivers)
            vpl1, lpl1 = protection_levels_h1(
                s_vert, s_lat, self._b_values(t, vis, rx, rx_fault_m), s2_h1, self.k_md
            )
            few = vis.sum(axis=1) < MIN_SATS_H1
            lv["vpl_h1_m"], lv["lpl_h1_m"] = (
                np.where(few, np.nan, vpl1),
                np.where(few, np.nan, lpl1),
            )
        else:
            lv["vpl_h1_m"], lv["lpl_h1_m"] = np.zeros_like(t), np.zeros_like(t)
        lv["vpl_m"] = np.fmax(lv["vpl_h0_m"], lv["vpl_h1_m"])  # VPL = max(VPL_H0, VPL_H1)
        lv["lpl_m"] = np.fmax(lv["lpl_h0_m"], lv["lpl_h1_m"])
        return lv

    def geometry(
        self,
        t_s: ArrayLike,
        lat_rad: ArrayLike,
        lon_rad: ArrayLike,
        h_m: ArrayLike,
        v_n_mps: ArrayLike,
    ) -> GbasGeometry:
        """Solution geometry, σ's, protection levels and availability at the GBAS epochs.

        Parameters
        ----------
        t_s : ``(T,)`` epochs, s of simulated time.
        lat_rad, lon_rad, h_m : ``(T,)`` truth GNSS antenna position (rad, rad, ellipsoidal m).
        v_n_mps : ``(T, 3)`` truth NED velocity, m/s (its horizontal speed enters σ_iono).
        """
        t, lat, lon, h = (
            np.atleast_1d(np.asarray(x, np.float64)) for x in (t_s, lat_rad, lon_rad, h_m)
        )
        el, az, vis, prn, r_sat = self._satellites(t, lat, lon, h)
        dev = deviations(self.fas, lat, lon, h)
        air, ref = Receiver(lat, lon, h, el, az), (self.ref_lat_rad, self.ref_lon_rad, self.ref_h_m)
        more = (self.m_receivers, self.smoothing_tau_s, dev)
        threats = threat_errors(self.threats, t, prn, vis, air, r_sat, ref, *more)
        el_used = np.where(vis, el, np.pi / 2)  # finite σ everywhere; weights zero when unused
        sigmas = self._sigmas(el_used, lat, lon, h, np.atleast_2d(np.asarray(v_n_mps, np.float64)))
        sigma = np.sqrt(sigmas[0] ** 2 + sigmas[1])  # σ_i² = σ²_gnd + σ²_tropo + σ²_air + σ²_iono
        G = approach_design_matrix(el, az, self.fas.course_rad)
        S, P, solvable = weighted_projection(G, sigma, vis)
        s_vert, s_lat = vertical_lateral_rows(S, self.fas.gpa_rad)
        lv = self._levels(t, vis, s_vert, s_lat, sigmas, threats.rx_m)
        out = outage_mask(t, self.outages, dev.dist_to_ltp_m, dev.h_above_ltp_m)
        if self.fixed_limits_m is None:  # CAT I scaled with height and distance (Tables B-68/B-69)
            val, lal = cat1_alert_limits(self.fas, dev.dist_to_ltp_m, dev.h_above_ltp_m)
        else:  # [integrity] alert_limits = "fixed"
            val, lal = (np.full(t.shape, x, dtype=np.float64) for x in self.fixed_limits_m)
        n = vis.sum(axis=1)
        enough = n >= (MIN_SATS_H1 if self.h1_active else MIN_SATS_H0)
        shown = ~out & solvable
        with np.errstate(invalid="ignore"):  # NaN levels compare False: not available
            available = shown & enough & (lv["vpl_m"] <= val) & (lv["lpl_m"] <= lal)
        C_na = approach_to_ned_matrix(self.fas)
        cov = np.where(shown[:, None, None], C_na @ P[:, :3, :3] @ C_na.T, np.nan)
        fault_pr = threats.corrected_pr_m()  # before the projection: the same S as the nominal
        fault_a = np.einsum("tin,tn->ti", S[:, :3, :], np.where(vis, fault_pr, 0.0))
        return GbasGeometry(
            t_s=t,
            n_sats=np.where(out, 0, n),
            available=available,
            in_outage=out,
            **{k: np.where(shown, v, np.nan) for k, v in lv.items()},
            val_m=val,
            lal_m=lal,
            cov_ned_m2=cov,
            lat_rad=lat,
            lon_rad=lon,
            h_m=h,
            prn=prn,
            visible=vis,
            el_rad=el,
            az_rad=az,
            sigma_pr_m=np.where(vis, sigma, np.nan),
            s_a=S[:, :3, :],
            s_vert=s_vert,
            s_lat=s_lat,
            C_na=C_na,
            gpa_rad=self.fas.gpa_rad,
            fault_pr_m=fault_pr,
            fault_ned_m=fault_a @ C_na.T,
            threats=threats,
        )

    def fix_errors(self, geometry: GbasGeometry, runs: ArrayLike, chunk: int = 128) -> Array:
        """Fix errors ``err_ned_m (R, T, 3)`` (fix − truth antenna, m); NaN where unavailable.

        Per run and satellite a unit Gauss–Markov sequence (τ = ``error_tau_s``), scaled to the
        true σ = ``error_fraction × σ_i`` and projected through S. Run r draws ``(T, N)`` normals
        from its own stream, so it is bit-identical whatever the batch; ``chunk`` bounds memory.
        """
        g = geometry
        runs = np.atleast_1d(np.asarray(runs, dtype=np.int64))
        T, N = g.visible.shape
        amp = g.s_a * np.where(g.visible, self.error_fraction * g.sigma_pr_m, 0.0)[:, None, :]
        phi, rise = self._phi(g.t_s), _rising(g.visible)
        err_a = np.empty((runs.size, T, 3))
        for c in range(0, runs.size, chunk):
            w = np.stack(
                [
                    generator(self.seed, int(r), Source.GBAS, 0).standard_normal((T, N))
                    for r in runs[c : c + chunk]
                ]
            )
            err_a[c : c + chunk] = np.einsum("rtn,tin->rti", unit_gauss_markov(w, phi, rise), amp)
        err_n = err_a @ g.C_na.T + g.fault_ned_m  # r_n = C_na r_a; the threats' error, common
        err_n[:, ~g.available] = np.nan
        return err_n


def _rising(vis: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Epochs at which a satellite enters the solution (visible now, not at the epoch before)."""
    before = np.vstack([np.zeros((1, vis.shape[1]), dtype=bool), vis[:-1]])
    return vis & ~before


def approach_errors(geometry: GbasGeometry, err_ned_m: ArrayLike) -> tuple[Array, Array]:
    """Fix errors in the DO-253 sense: ``(err_vert_m, err_xtrack_m)``, each ``(R, T)``.

    ``err_vert = e_up + e_x·tan(GPA)`` (the direction s_vert projects on; σ_vert is its σ) and
    ``err_xtrack = −e_y`` (right of the course, cosim's cross-track axis; σ_lat is its σ), from
    the approach-frame error ``e_a = C_naᵀ e_n`` (y left, Annex 10 App. B 3.6.5.5.1).
    """
    e_a = np.asarray(err_ned_m, dtype=np.float64) @ geometry.C_na  # C_an = C_naᵀ on the last axis
    return e_a[..., 2] + e_a[..., 0] * np.tan(geometry.gpa_rad), -e_a[..., 1]


_TABLE_EPOCH_COLUMNS = (
    "available n_sats sigma_vert_m sigma_lat_m vpl_h0_m vpl_h1_m lpl_h0_m lpl_h1_m vpl_m lpl_m "
    "val_m lal_m"
).split()


def gbas_to_table(geometry: GbasGeometry, err_ned_m: ArrayLike, runs: ArrayLike) -> pd.DataFrame:
    """The ``gbas.parquet`` rows (docs/contracts.md) of the given runs, run-major.

    Parameters
    ----------
    geometry : the epochs' geometry.
    err_ned_m : ``(R, T, 3)`` fix errors from :meth:`GbasEmulator.fix_errors`.
    runs : ``(R,)`` run indices.

    The fix is truth antenna + error (NaN while unavailable); ``val_m`` and ``lal_m`` are added,
    and the threats: ``threat_active`` and their share of the fix error ``fault_vert_m``
    (``Σ s_vert,i·e_i``, up) and ``fault_xtrack_m`` (``−Σ s_lat,i·e_i``: ``s_lat`` projects on the
    approach frame's y axis, left of the course; cosim's cross-track axis points right).
    """
    g = geometry
    runs = np.atleast_1d(np.asarray(runs, dtype=np.int64))
    lat, lon, h = geo.ned_to_lla(np.asarray(err_ned_m), g.lat_rad, g.lon_rad, g.h_m)
    n_runs, T = lat.shape
    per_epoch = {name: np.tile(getattr(g, name), n_runs) for name in _TABLE_EPOCH_COLUMNS}
    columns = {"run": np.repeat(runs, T), "t_s": np.tile(g.t_s, n_runs)}
    columns |= {"available": per_epoch.pop("available"), "n_sats": per_epoch.pop("n_sats")}
    columns |= {
        "lat_deg": np.rad2deg(lat).ravel(),
        "lon_deg": np.rad2deg(lon).ravel(),
        "h_m": h.ravel(),
    }
    fault_vert = np.sum(g.s_vert * np.where(g.visible, g.fault_pr_m, 0.0), axis=-1)
    fault_xtrack = -np.sum(g.s_lat * np.where(g.visible, g.fault_pr_m, 0.0), axis=-1)
    columns |= per_epoch
    columns["threat_active"] = np.tile(g.threats.active_at(g.t_s), n_runs)
    columns["fault_vert_m"], columns["fault_xtrack_m"] = (
        np.tile(fault_vert, n_runs),
        np.tile(fault_xtrack, n_runs),
    )
    return pd.DataFrame(columns)
