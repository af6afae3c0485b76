"""The claims statistics (cosim.study.claims): improvement factors, bridged outages, bootstrap
and Clopper-Pearson intervals against known tables and closed forms."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from cosim.study import claims


def claims_table(factor: float, n: int = 40) -> pd.DataFrame:
    """K = 3 errors e, K = 1 errors factor · e; bridged up to 10 s (K = 3) and 5 s (K = 1)."""
    rng = np.random.default_rng(3)
    rows = []
    for d in (1.0, 5.0, 10.0, 15.0):
        e = rng.lognormal(0.0, 0.3, n) * d
        for conf, k, scale, bridged_to in (
            ("single", 1, factor, 5.0),
            ("orthogonal-3", 3, 1.0, 10.0),
        ):
            rows.append(
                pd.DataFrame(
                    {
                        "configuration": conf,
                        "imu_count": k,
                        "kind": "sweep",
                        "outage_s": d,
                        "run": np.arange(n),
                        "coast_err_pos_max_m": scale * e,
                        "bridged": d <= bridged_to,
                        "bridged_vert": d <= bridged_to,
                        "coast_epochs": 10 * int(d),
                        "coast_mi_epochs": 0,
                        "coast_hmi_epochs": 0,
                    }
                )
            )
    return pd.concat(rows, ignore_index=True)


def test_improvement_factor_and_bridged_outages_of_a_known_table():
    df = claims_table(2.0)
    f = claims.improvement_factors(df, 500)
    for v in f["by_duration"].values():  # K=1 errors are exactly twice K=3's, run by run
        assert v["value"] == pytest.approx(2.0, rel=1e-12)
        assert v["ci95"] == pytest.approx([2.0, 2.0], rel=1e-12)
    assert claims.max_bridged(df, "orthogonal-3", 0.95, 500)["value"] == 10.0
    assert claims.max_bridged(df, "single", 0.95, 500)["value"] == 5.0
    table, _ = claims.build_claims(df, 0.95, 500)
    ids = [c["id"] for c in table]
    assert ids == [
        "factor-sweep-ratio-of-means",
        "factor-sweep-mean-of-ratios",
        "trend",
        "bridged-vertical-k3",
        "bridged-vertical-k1",
        "bridged-both-k3",
        "bridged-both-k1",
        "integrity",
    ]
    # both factor statistics are 2 run by run; trend (equal factors: the difference is 0, not
    # > 0); 10 s and 5 s for both criteria; integrity (no per-method columns: one row)
    assert [c["agrees"] for c in table] == [True, True, False, True, True, True, True, True]
    assert table[2]["measured"] == pytest.approx(0.0, abs=1e-12)
    assert table[0]["theory"] == pytest.approx(np.sqrt(3.0))


def test_mean_of_ratios_is_the_mean_of_each_runs_ratio():
    """The two statistics differ (Jensen): errors K = 1 = 2 · K = 3 · u with u = 0.5 or 1.5 in
    alternate runs: ratio of means 2 · mean(u e) / mean(e), mean of ratios 2 · mean(u) = 2."""
    df = claims_table(2.0, 40)
    one = df["imu_count"] == 1
    u = np.where(df.loc[one, "run"] % 2 == 0, 0.5, 1.5)
    df.loc[one, "coast_err_pos_max_m"] *= u
    mor = claims.improvement_factors(df, 300, statistic="mean_of_ratios")["by_duration"]
    rom = claims.improvement_factors(df, 300, statistic="ratio_of_means")["by_duration"]
    for d in mor:
        assert mor[d]["value"] == pytest.approx(2.0, rel=1e-12)
        g = df[(df["outage_s"] == float(d))]
        e1 = g[g["imu_count"] == 1]["coast_err_pos_max_m"].to_numpy()
        e3 = g[g["imu_count"] == 3]["coast_err_pos_max_m"].to_numpy()
        assert rom[d]["value"] == pytest.approx(e1.mean() / e3.mean(), rel=1e-12)
        assert mor[d]["ci95"][0] <= 2.0 <= mor[d]["ci95"][1]
    with pytest.raises(ValueError, match="statistic"):
        claims.improvement_factors(df, 300, statistic="median")


def test_explanations_have_one_row_per_claim_and_every_variant():
    base = claims_table(1.4)
    better = claims_table(2.0)
    rows = claims.explain_claims({"baseline": base, "perfect-gbas": better}, 0.95, 300)
    assert [r["id"] for r in rows] == [c["id"] for c in claims.build_claims(base, 0.95, 300)[0]]
    first = rows[0]
    assert set(first["values"]) == {"baseline", "perfect-gbas"}
    assert first["values"]["perfect-gbas"]["measured"] == pytest.approx(2.0)
    assert not first["values"]["baseline"]["agrees"] and first["closest"] == "perfect-gbas"


def test_bootstrap_interval_covers_the_true_ratio():
    # noisy pairs with a true ratio of 1.7: the 95 % interval of 200 runs contains it and is
    # narrower than ±0.3 (the ratio's standard error here is ≈ 0.06)
    rng = np.random.default_rng(8)
    df = claims_table(1.0, 200)
    one = df["imu_count"] == 1
    df.loc[one, "coast_err_pos_max_m"] = df.loc[one, "coast_err_pos_max_m"] * rng.lognormal(
        np.log(1.7), 0.3, one.sum()
    )
    f = claims.improvement_factors(df, 2000)["by_duration"]["10"]
    assert f["ci95"][0] < 1.7 * np.exp(0.045) < f["ci95"][1]  # E[lognormal] = 1.7·e^(σ²/2)
    assert f["ci95"][1] - f["ci95"][0] < 0.6


def test_clopper_pearson_against_closed_forms():
    lo, hi = claims.clopper_pearson(0, 40)
    assert lo == 0.0 and hi == pytest.approx(1 - 0.025 ** (1 / 40), rel=1e-9)
    lo, hi = claims.clopper_pearson(40, 40)
    assert hi == 1.0 and lo == pytest.approx(0.025 ** (1 / 40), rel=1e-9)


def test_max_bridged_stops_at_the_first_duration_not_bridged():
    d = np.array([1.0, 5.0, 10.0, 15.0])
    frac = np.array([[1.0, 0.96, 0.5, 1.0], [0.9, 1.0, 1.0, 1.0], [1.0, 1.0, 1.0, 1.0]])
    assert list(claims._max_bridged(d, frac, 0.95)) == [5.0, 0.0, 15.0]
