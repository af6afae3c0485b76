"""A chunk's exact reductions (cosim.study.chunk): coast statistics, run rows, outage curves
and Stanford counts, each independent of the batch and adding up exactly across chunks."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pandas as pd

from cosim.study import chunk


def synthetic_series(runs: np.ndarray, seed: int = 0) -> SimpleNamespace:
    """A Series-shaped record: 10 Hz, 30 s, outage from 10 s to 15 s, errors growing as t²."""
    t = np.round(np.arange(301) * 0.1, 9)
    avail = ~((t >= 10.0) & (t < 15.0))
    rng = np.random.default_rng(seed)
    R = runs.size
    coast_t = np.clip(t - 10.0, 0.0, None) * ~avail
    err = rng.normal(0.0, 0.3, (R, t.size, 3)) + (0.1 * coast_t**2)[None, :, None] * [
        1.0,
        0.5,
        -0.2,
    ]
    vpl = 3.0 + 0.5 * coast_t[None, :] ** 2 + 0.01 * rng.random((R, t.size))
    return SimpleNamespace(
        runs=runs,
        t_s=t,
        err_ned_m=err,
        err_vert_m=-err[..., 2],
        err_xtrack_m=err[..., 1],
        gbas_available=avail,
        vpl_m=vpl,
        lpl_m=2 * vpl,
        val_m=np.full((R, t.size), 10.0),
        lal_m=np.full((R, t.size), 40.0),
        levels_m={"ekf": (vpl, 2 * vpl), "analytic_paper": (0.5 * vpl, vpl)},
    )


def test_coast_statistics_against_the_errors():
    s = synthetic_series(np.arange(4, dtype=np.int64))
    c = chunk.coast_statistics(s)
    coast = ~s.gbas_available
    pos = np.linalg.norm(s.err_ned_m, axis=-1)[:, coast]
    assert list(c["outage_start_s"]) == [10.0] * 4 and list(c["outage_end_s"]) == [15.0] * 4
    np.testing.assert_allclose(c["coast_err_pos_max_m"], pos.max(axis=1), rtol=1e-15)
    np.testing.assert_allclose(c["coast_err_pos_mean_m"], pos.mean(axis=1), rtol=1e-14)
    np.testing.assert_allclose(c["coast_err_pos_end_m"], pos[:, -1], rtol=1e-15)
    assert (c["coast_epochs"] == 50).all()
    # VPL = 3 + 0.5 t² passes VAL = 10 m at t = √14 ≈ 3.74 s: epochs 3.8 … 4.9 s alert
    assert (c["coast_alert_epochs"] == 12).all()
    assert (c["coast_val_min_m"] == 10.0).all()
    # every PL method scored: VPL/2 = 1.5 + 0.25 t² passes 10 m at t = √34 ≈ 5.8 s (after
    # the 5 s outage): bridged; its lower PL is below the t² error (MI) from t ≈ 4 s on
    assert c["bridged_vert_analytic_paper"].all() and not c["bridged_vert_ekf"].any()
    assert (c["coast_mi_epochs_ekf"] <= c["coast_mi_epochs_analytic_paper"]).all()


def _runs_of(s: SimpleNamespace, idx: slice) -> SimpleNamespace:
    shared = ("t_s", "gbas_available")
    out = {k: (v if k in shared else v[idx]) for k, v in vars(s).items() if k != "levels_m"}
    out["levels_m"] = {m: (v[idx], l_[idx]) for m, (v, l_) in s.levels_m.items()}
    return SimpleNamespace(**out)


def test_run_rows_do_not_depend_on_the_batch():
    whole = synthetic_series(np.arange(7, dtype=np.int64))
    alone = pd.concat([chunk.coast_statistics(_runs_of(whole, slice(i, i + 1))) for i in range(7)])
    pd.testing.assert_frame_equal(
        alone.reset_index(drop=True), chunk.coast_statistics(whole), check_exact=True
    )


def test_curves_of_chunks_add_up_exactly_to_the_curves_of_all_runs():
    runs = np.arange(9, dtype=np.int64)
    whole = synthetic_series(runs)
    parts = []
    for idx in (slice(0, 2), slice(2, 7), slice(7, 9)):
        parts.append(chunk.outage_curves(_runs_of(whole, idx), 5.0))
    keys = ["offset", "offset_s"]
    agg = {c: ("max" if c.startswith("max_") else "sum") for c in parts[0].columns if c not in keys}
    combined = pd.concat(parts).groupby(keys, sort=True).agg(agg).reset_index()
    pd.testing.assert_frame_equal(combined, chunk.outage_curves(whole, 5.0), check_exact=True)
    c = chunk.outage_curves(whole, 5.0)
    assert c["offset_s"].iloc[0] == -chunk.CURVE_PRE_S and c["offset_s"].iloc[-1] == 5.0 + 15.0
    at0 = c[c["offset"] == 0].iloc[0]
    err_h = np.hypot(whole.err_ned_m[:, 100, 0], whole.err_ned_m[:, 100, 1])
    assert at0["n_err_h"] == 9
    assert abs(at0["sum_err_h_um"] / 9e6 - err_h.mean()) < 1e-6  # µm rounding of 9 values


def test_stanford_counts_every_epoch_once():
    s = synthetic_series(np.arange(3, dtype=np.int64))
    st = chunk.stanford_counts(s)
    for axis in ("vert", "lat"):
        assert st.loc[st["axis"] == axis, "count"].sum() == 3 * s.t_s.size
