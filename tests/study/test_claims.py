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
    # factor; trend (equal factors: the difference is 0, not > 0); 10 s and 5 s twice; integrity
    assert [c["agrees"] for c in table] == [True, False, True, True, True, True, True]
    assert table[1]["measured"] == pytest.approx(0.0, abs=1e-12)
    assert table[0]["theory"] == pytest.approx(np.sqrt(3.0))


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
