"""nav.parquet's stored precision (docs/performance.md): positions within 13 µm, every real column
float32 on a 2^-20 grid (or within float32's 24 bits above 16), at a third of the float64 size."""

import numpy as np
import pandas as pd
import pytest

import cosim
from cosim.io import NAV_DICTIONARY, ParquetParts, stored_nav
from cosim.metrics import nav_table
from cosim.sim import prepare_truth, simulate


@pytest.fixture(scope="module")
def tables():
    sc = cosim.load_scenario(
        None,
        **{"scenario.duration_s": 60.0, "gbas.outages": [{"start_s": 20.0, "duration_s": 10.0}]},
    )
    series, _ = simulate(sc, prepare_truth(sc), np.arange(3))
    raw = nav_table(series)
    return raw, stored_nav(raw)


def test_positions_are_kept_to_well_below_a_millimetre(tables):
    raw, kept = tables
    deg_m = 6_378_137.0 * np.pi / 180.0  # metres per degree of arc on the equator, an upper bound
    for name in ("lat_deg", "lon_deg"):
        assert kept[name].dtype == np.float64
        assert np.abs(kept[name] - raw[name]).max() * deg_m <= 2.0**-33 * deg_m < 1.3e-5
    assert np.abs(kept["h_m"] - raw["h_m"]).max() <= 2.0**-21


def test_every_other_column_is_within_its_stated_precision(tables):
    raw, kept = tables
    assert kept["t_s"].equals(raw["t_s"])  # the truth's clock, exact
    for name in raw.columns:
        if name in ("lat_deg", "lon_deg", "h_m", "t_s"):
            continue
        x, y = raw[name].to_numpy(), kept[name].to_numpy()
        if raw[name].dtype != np.float64:
            assert np.array_equal(x, y), name  # integers and flags exact (narrower types)
            continue
        assert kept[name].dtype == np.float32, name
        assert np.array_equal(np.isnan(x), np.isnan(y)), name
        ok = np.isfinite(x)
        # half the grid step, or half a float32 unit in the last place (2^-24 relative) above 16
        bound = np.maximum(2.0**-21, np.abs(x[ok]) * 2.0**-24)
        assert np.all(np.abs(y[ok].astype(np.float64) - x[ok]) <= bound), name


def test_nav_parquet_is_at_least_three_times_smaller(tables, tmp_path):
    raw, kept = tables
    before = tmp_path / "before.parquet"
    raw.to_parquet(before, index=False)  # the former file: float64, pandas' default writer
    parts = ParquetParts(tmp_path / "nav.parquet", NAV_DICTIONARY)
    parts.write(kept)
    parts.commit()
    ratio = before.stat().st_size / (tmp_path / "nav.parquet").stat().st_size
    # measured 3.3 on these 60 s runs and 3.8 on 300 s ones (723 -> ~215 kB per run in a
    # 250-run chunk of the default scenario: the dictionary columns shrink with more runs)
    assert ratio >= 3.0
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "nav.parquet"), kept)
