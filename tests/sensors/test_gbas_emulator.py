"""The GBAS emulator along a flown approach: bands over a day, overbounding fix errors, outages,
availability, gbas.parquet and bad input."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.stats import norm
from support.gbas import epoch_times

from cosim import geo
from cosim.approach import deviations, path_point
from cosim.errors import InputError
from cosim.io import read_table, write_parquet_atomic
from cosim.scenario import Outage, default_scenario, load_scenario
from cosim.sensors import constellation as cst
from cosim.sensors import do253, gbas

SPEED_MPS = 70.0
GBAS_COLUMNS = [
    "run",
    "t_s",
    "available",
    "n_sats",
    "lat_deg",
    "lon_deg",
    "h_m",
    "sigma_vert_m",
    "sigma_lat_m",
    "vpl_h0_m",
    "vpl_h1_m",
    "lpl_h0_m",
    "lpl_h1_m",
    "vpl_m",
    "lpl_m",
]


def _emulator(**changes) -> gbas.GbasEmulator:
    return dataclasses.replace(gbas.GbasEmulator.from_scenario(default_scenario()), **changes)


def _approach(em: gbas.GbasEmulator, duration_s: float = 300.0, start_m: float = 22000.0):
    """A straight-in descent on the glide path at 70 m/s: epochs, antenna position, velocity."""
    t = epoch_times(em, duration_s)
    lat, lon, h = path_point(em.fas, start_m - SPEED_MPS * t)
    c, g = em.fas.course_rad, em.fas.gpa_rad
    v_n = np.tile(SPEED_MPS * np.array([math.cos(c), math.sin(c), math.tan(g)]), (t.size, 1))
    return t, lat, lon, h, v_n


def _subset(alm: cst.Almanac, prns) -> cst.Almanac:
    idx = np.flatnonzero(np.isin(alm.prn, prns))
    return cst.Almanac(
        **{k: (v[idx] if isinstance(v, np.ndarray) else v) for k, v in alm.__dict__.items()}
    )


@pytest.mark.parametrize("name", ["mops-24", "sps-24"])
def test_edve_over_a_day_is_in_the_plausible_band(name):
    """24 satellites seen from 52° N with a 5° mask: 6–11 in view (SPS PS availability figures,
    textbook range for a 24-slot constellation at mid latitudes). GAD B / AAD B, M = 3: VPL_H0 of
    a few metres (1.5–6 m, median 2–4 m), the magnitude GBAS CAT I availability studies report."""
    em = _emulator(almanac=cst.constellation(name), outages=())
    t = np.arange(0.0, 86400.0, 60.0)
    lat, lon, h = path_point(em.fas, np.full(t.size, 5000.0))  # 5 km out, 277 m above the LTP
    with np.errstate(all="raise"):
        g = em.geometry(t, lat, lon, h, np.zeros((t.size, 3)))
    assert 6 <= g.n_sats.min() and g.n_sats.max() <= 11
    assert 7.0 <= g.n_sats.mean() <= 9.0
    assert 1.5 <= g.vpl_h0_m.min() and g.vpl_h0_m.max() <= 6.0
    assert 2.0 <= np.median(g.vpl_h0_m) <= 4.0
    assert 0.5 <= g.lpl_h0_m.min() and g.lpl_h0_m.max() <= 5.0
    assert np.all(g.vpl_m >= g.vpl_h0_m) and np.all(g.vpl_m >= g.vpl_h1_m)
    assert g.available.all()  # VAL at 277 m above the LTP is 30.7 m


def test_sigmas_are_the_sum_of_the_budget_terms():
    em = _emulator()
    t, lat, lon, h, v_n = _approach(em, 10.0)
    g = em.geometry(t, lat, lon, h, v_n)
    k, el = 0, g.el_rad[0][g.visible[0]]
    r_ref = geo.lla_to_ecef(em.ref_lat_rad, em.ref_lon_rad, em.ref_h_m)
    x_air = np.linalg.norm(geo.lla_to_ecef(lat[k], lon[k], h[k]) - r_ref)
    want = np.sqrt(
        do253.sigma_pr_gnd_m(el, "B", 3) ** 2
        + do253.sigma_pr_air_m(el, "B") ** 2
        + do253.sigma_tropo_m(el, h[k] - em.ref_h_m, 10.0, 8300.0) ** 2
        + do253.sigma_iono_m(el, x_air, SPEED_MPS, 4e-6, 100.0) ** 2
    )
    np.testing.assert_allclose(g.sigma_pr_m[0][g.visible[0]], want, rtol=1e-12)
    # the covariance the navigator takes as R is symmetric positive definite and gives σ_vert
    C = g.cov_ned_m2[k]
    np.testing.assert_allclose(C, C.T, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(C) > 0)
    v_a = np.array([math.tan(em.fas.gpa_rad), 0.0, 1.0])
    P_a = g.C_na.T @ C @ g.C_na
    assert g.sigma_vert_m[k] ** 2 == pytest.approx(v_a @ P_a @ v_a, rel=1e-10)


@pytest.fixture(scope="module")
def thousand_runs():
    em = _emulator(outages=())
    t, lat, lon, h, v_n = _approach(em)
    with np.errstate(all="raise"):
        g = em.geometry(t, lat, lon, h, v_n)
        return em, g, em.fix_errors(g, np.arange(1000))


def test_fix_error_spread_is_the_configured_fraction_of_sigma(thousand_runs):
    em, g, err = thousand_runs
    assert g.available.all() and err.shape == (1000, g.t_s.size, 3)
    e_vert, e_xtrack = gbas.approach_errors(g, err)
    # 1000 runs × 300 s with τ = 100 s: about 1000·(1 + 300/200) independent samples, so the
    # pooled std is known to ≈ 1.5 %; 5 % is the acceptance tolerance (> 3σ)
    for e, sigma in ((e_vert, g.sigma_vert_m), (e_xtrack, g.sigma_lat_m)):
        ratio = np.sqrt(np.mean((e / sigma) ** 2))
        assert ratio == pytest.approx(em.error_fraction, rel=0.05)
    # the overbound: the tails are thinner than the Gaussian of the broadcast σ_vert
    for k in (2, 3, 4):
        frac = np.mean(np.abs(e_vert) > k * g.sigma_vert_m)
        assert frac < 2 * norm.sf(k), k


def test_fix_errors_are_time_correlated_not_white(thousand_runs):
    em, g, err = thousand_runs
    e_vert, _ = gbas.approach_errors(g, err)
    z = e_vert / g.sigma_vert_m

    def rho(lag: int) -> float:
        return float(np.mean(z[:, :-lag] * z[:, lag:]) / np.mean(z**2))

    # 0.5 s apart the errors are nearly the same (e^(−0.005) = 0.995); 100 s apart e^(−1) while
    # the same satellites stay in view (slow geometry change); 1000 runs give ±0.03 on ρ
    assert rho(1) > 0.98
    assert rho(200) == pytest.approx(math.exp(-1.0), abs=0.08)


def test_each_run_is_the_same_whatever_the_batch(thousand_runs):
    em, g, err = thousand_runs
    some = em.fix_errors(g, np.array([7, 3, 999]), chunk=2)
    np.testing.assert_array_equal(some, err[[7, 3, 999]])


def test_rising_satellite_enters_with_a_fresh_error():
    em = _emulator(outages=())
    t = np.arange(0.0, 3600.0, 5.0)  # an hour: satellites rise and set
    lat, lon, h = path_point(em.fas, np.full(t.size, 3000.0))
    g = em.geometry(t, lat, lon, h, np.zeros((t.size, 3)))
    assert np.any(g.visible[1:] & ~g.visible[:-1]) and np.any(~g.visible[1:] & g.visible[:-1])
    err = em.fix_errors(g, np.arange(400))
    e_vert, _ = gbas.approach_errors(g, err)
    ratio = np.sqrt(np.nanmean((e_vert / g.sigma_vert_m) ** 2, axis=0))
    # the spread stays at the fraction through every rise and set: 400 runs give ±3.5 % (1σ) on
    # one epoch's RMS, so 20 % bounds the worst of 720 epochs and 5 % their mean
    assert np.all(np.abs(ratio / em.error_fraction - 1.0) < 0.2)
    assert abs(ratio.mean() / em.error_fraction - 1.0) < 0.05


# --- outages, availability, the table ----------------------------------------------------------


def test_scheduled_outage_is_honoured_to_the_epoch():
    em = _emulator(outages=(Outage(start_s=200.0, duration_s=10.0),))
    t, lat, lon, h, v_n = _approach(em)
    with np.errstate(all="raise"):
        g = em.geometry(t, lat, lon, h, v_n)
        err = em.fix_errors(g, np.arange(3))
        df = gbas.gbas_to_table(g, err, np.arange(3))
    out = np.flatnonzero(~g.available)
    np.testing.assert_array_equal(t[out], np.arange(200.0, 210.0, 0.5))  # 200.0 … 209.5
    assert g.in_outage[out].all() and np.all(g.n_sats[out] == 0)
    assert np.isnan(g.vpl_m[out]).all() and np.isnan(g.cov_ned_m2[out]).all()
    assert np.all(g.n_sats[~g.in_outage] >= 5)
    assert df[df.available].lat_deg.notna().all()
    assert df[~df.available].lat_deg.isna().all() and (~df.available).sum() == 3 * 20


@pytest.mark.parametrize(("key", "value"), [("at_height_m", 300.0), ("at_distance_m", 8000.0)])
def test_outage_placed_by_height_or_distance(key, value):
    em = _emulator(outages=(Outage(**{key: value, "duration_s": 5.0}),))
    t, lat, lon, h, v_n = _approach(em)
    g = em.geometry(t, lat, lon, h, v_n)
    dev = deviations(em.fas, lat, lon, h)
    series = dev.h_above_ltp_m if key == "at_height_m" else dev.dist_to_ltp_m
    k0 = int(np.flatnonzero(series <= value)[0])  # the first epoch at or below the trigger
    np.testing.assert_array_equal(np.flatnonzero(g.in_outage), np.arange(k0, k0 + 10))


def test_outage_never_reached_is_an_input_error():
    em = _emulator(outages=(Outage(at_height_m=5.0, duration_s=5.0),))
    with pytest.raises(InputError, match=r"gbas.outages\[0\].at_height_m = 5: never reached"):
        em.geometry(*_approach(em))


def test_unavailable_when_vpl_exceeds_val():
    em = _emulator(outages=(), fas=dataclasses.replace(_emulator().fas, fasval_m=1.0))
    t, lat, lon, h, v_n = _approach(em)
    g = em.geometry(t, lat, lon, h, v_n)
    want = (g.vpl_m <= g.val_m) & (g.lpl_m <= g.lal_m)
    np.testing.assert_array_equal(g.available, want)
    assert want.any() and not want.all()  # VAL shrinks to 1 m near the threshold
    assert np.isnan(em.fix_errors(g, [0])[0, ~want]).all()


def test_too_few_satellites():
    em = _emulator(outages=())
    t, lat, lon, h, v_n = _approach(em, 20.0)
    prns = em.geometry(t, lat, lon, h, v_n).prn
    for n, solution, available in ((5, True, True), (4, True, False), (3, False, False)):
        sub = dataclasses.replace(em, almanac=_subset(em.almanac, prns[:n]))
        g = sub.geometry(t, lat, lon, h, v_n)
        assert np.all(g.n_sats == n)
        assert np.isfinite(g.vpl_h0_m).all() == solution
        assert g.available.all() == available and (g.available.any() == available)
        if n == 4:
            assert np.isnan(g.vpl_h1_m).all()  # H1 needs a redundant satellite (do253.MIN_SATS_H1)


def test_gbas_parquet_columns_and_fix_position(tmp_path: Path):
    em = _emulator()
    t, lat, lon, h, v_n = _approach(em)
    g = em.geometry(t, lat, lon, h, v_n)
    runs = np.array([4, 9])
    err = em.fix_errors(g, runs)
    df = gbas.gbas_to_table(g, err, runs)
    assert list(df.columns[: len(GBAS_COLUMNS)]) == GBAS_COLUMNS
    assert len(df) == 2 * t.size and df.available.dtype == bool
    write_parquet_atomic(tmp_path / "gbas.parquet", df)
    back = read_table(tmp_path / "gbas.parquet")
    pd.testing.assert_frame_equal(back, df)
    # fix = truth antenna + error: back to NED at the truth, to well below a millimetre
    r9 = back[back.run == 9]
    ok = r9.available.to_numpy()
    r_n = geo.lla_to_ned(np.deg2rad(r9.lat_deg), np.deg2rad(r9.lon_deg), r9.h_m, lat, lon, h)
    np.testing.assert_allclose(r_n[ok], err[1][ok], atol=1e-6)
    np.testing.assert_array_equal(r9.n_sats, g.n_sats)


# --- bad input -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("line", "field"),
    [
        ('gad = "D"', "gbas.gad"),
        ('aad = "C"', "gbas.aad"),
        ("reference_receivers = 5", "gbas.reference_receivers"),
        ("reference_receivers = 1", "gbas.reference_receivers"),
        ("mask_deg = 35.0", "gbas.mask_deg"),
        ("mask_deg = -1.0", "gbas.mask_deg"),
    ],
)
def test_bad_gbas_scenario_is_an_input_error(tmp_path: Path, line, field):
    p = tmp_path / "bad.toml"
    p.write_text(f"[gbas]\n{line}\n", encoding="utf-8")
    with pytest.raises(InputError, match=rf"{p}: {field}") as info:
        load_scenario(p)
    assert info.value.exit_status == 2


def test_missing_almanac_in_scenario_is_an_input_error(tmp_path: Path):
    p = tmp_path / "alm.toml"
    p.write_text('[gbas]\nconstellation = "no-such-almanac.txt"\n', encoding="utf-8")
    with pytest.raises(InputError, match="no-such-almanac.txt"):
        gbas.GbasEmulator.from_scenario(load_scenario(p), base_dir=tmp_path)


def test_k_multipliers_follow_the_receiver_count():
    for m in (2, 3, 4):
        sc = default_scenario().with_updates({"gbas": {"reference_receivers": m}})
        em = gbas.GbasEmulator.from_scenario(sc)
        assert (em.k_ffmd, em.k_md) == (do253.K_FFMD[m], do253.K_MD[m])
    sc = default_scenario().with_updates({"gbas": {"k_ffmd": 6.0, "k_md": 3.0}})
    assert (
        gbas.GbasEmulator.from_scenario(sc).k_ffmd,
        gbas.GbasEmulator.from_scenario(sc).k_md,
    ) == (6.0, 3.0)


def test_unhealthy_satellite_is_never_used():
    em = _emulator(outages=())
    t, lat, lon, h, v_n = _approach(em, 20.0)
    g = em.geometry(t, lat, lon, h, v_n)
    health = em.almanac.health.copy()
    health[em.almanac.prn == g.prn[0]] = 63  # YUMA health word: all signals bad
    sick = dataclasses.replace(em, almanac=dataclasses.replace(em.almanac, health=health))
    g2 = sick.geometry(t, lat, lon, h, v_n)
    assert g.prn[0] not in g2.prn and np.all(g2.n_sats == g.n_sats - 1)
    assert np.all(g2.sigma_vert_m > g.sigma_vert_m)  # fewer satellites, a weaker solution


def test_alert_limits_at_each_epoch_are_cat1():
    em = _emulator(outages=())
    d = np.array([20000.0, 5000.0, 600.0])  # far (> 1340 ft, > 7500 m), mid, near the threshold
    lat, lon, h = path_point(em.fas, d)
    val, lal = gbas.alert_limits(em.fas, lat, lon, h)
    h_ft = ((d + em.fas.gpip_beyond_ltp_m) * math.tan(em.fas.gpa_rad)) / 0.3048
    # Annex 10 Tables B-68/B-69 with FASVAL 10 m, FASLAL 40 m (App. B 3.6.5.6); the path point's
    # height is above the tangent plane, so the mid value is recomputed from the deviations
    dev = deviations(em.fas, lat, lon, h)
    assert h_ft[0] > 1340 and 200 < h_ft[1] < 1340 and h_ft[2] < 200
    np.testing.assert_allclose(val, [43.35, 0.02925 * dev.h_above_ltp_m[1] / 0.3048 + 4.15, 10.0])
    np.testing.assert_allclose(lal, [69.15, 0.0044 * dev.dist_to_ltp_m[1] + 36.15, 40.0])
    g = em.geometry(np.arange(3) * 0.5, lat, lon, h, np.zeros((3, 3)))
    np.testing.assert_array_equal(g.val_m, val)
    np.testing.assert_array_equal(g.lal_m, lal)
