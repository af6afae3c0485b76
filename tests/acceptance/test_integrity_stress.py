"""The chosen (``ekf``) protection levels bound the error wherever cosim flies: the stress set.

K = 1 and K = 3 IMUs × {the default approach, a 30 s outage on short final, moderate turbulence
with a 15 kt crosswind, the Cessna 310} × the heading aid off / on, 100 runs of 300 s each
(300 100 epochs per cell). Zero misleading information (|err| > PL ≤ AL) in every cell, scored at
the protected point (the CG) with the DO-253 vertical and the alert limits at the estimated
position. The smallest PL/|error| of every cell is in docs/integrity.md ("The stress set").

Each flight is flown once (the truth cache); the runs of a cell are one batch.
"""

from __future__ import annotations

import numpy as np
import pytest

import cosim
from cosim.nav import scoring
from cosim.sim import prepare_truth, simulate

RUNS = 100
SCENARIOS = {
    "default": "edve-rwy26",
    "outage30": "edve-rwy26-outage30",
    "turbulence": "edve-rwy26-turbulence",
    "c310": "edve-rwy26-c310",
}
HEADING_AID = {"heading_aid_rate_hz": 1.0, "heading_aid_sigma_deg": 2.0}  # edve-rwy26-heading-aid
CELLS = [(name, k, aid) for name in SCENARIOS for k in (1, 3) for aid in (False, True)]


def _scenario(name: str, imu_count: int, heading_aid: bool) -> cosim.Scenario:
    sc = cosim.load_scenario(SCENARIOS[name], **{"imu.count": imu_count})
    assert sc.integrity.method == "ekf" and sc.integrity.protected_point == "cg"
    return sc.with_updates({"navigator": HEADING_AID}) if heading_aid else sc


def _min_ratio(err_m: np.ndarray, pl_m: np.ndarray, al_m: np.ndarray) -> float:
    """Smallest PL/|err| over the epochs where MI is possible (PL ≤ AL)."""
    usable = pl_m <= al_m
    return float(np.min(pl_m[usable] / np.abs(err_m[usable])))


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, imu_count, heading_aid",
    CELLS,
    ids=[f"{n}-K{k}-{'aid' if a else 'noaid'}" for n, k, a in CELLS],
)
def test_no_misleading_information_in_any_cell(name: str, imu_count: int, heading_aid: bool):
    sc = _scenario(name, imu_count, heading_aid)
    with np.errstate(all="raise"):
        s, _ = simulate(sc, prepare_truth(sc), np.arange(RUNS))
    assert s.err_vert_m.shape == (RUNS, 3001)
    score = scoring.score_epochs(s.err_vert_m, s.err_xtrack_m, s.vpl_m, s.lpl_m, s.val_m, s.lal_m)
    assert score.counts.mi_epochs == 0, (name, imu_count, heading_aid, score.counts)
    # Measured smallest PL/|error| (docs/integrity.md): vertical 2.26 … 2.46 in every cell,
    # lateral 1.12 (c310, K = 1, no aid) … 2.48. Above 1 means a bound at every usable epoch.
    assert _min_ratio(s.err_vert_m, s.vpl_m, s.val_m) > 1.0
    assert _min_ratio(s.err_xtrack_m, s.lpl_m, s.lal_m) > 1.0
    # the approach was usable: the PLs are within the limits with GBAS (not a vacuous zero)
    assert np.mean(s.vpl_m[:, s.gbas_available] <= s.val_m[:, s.gbas_available]) > 0.95
    sigma_psi_deg = np.degrees(np.max(s.sigma_heading_rad[:, s.t_s >= 100.0]))
    if heading_aid:  # the aid holds the heading σ near 0.6–0.8° (2° at 1 Hz)
        assert sigma_psi_deg < 1.0
    elif name != "turbulence":  # straight and calm: heading all but unobservable (15–26° max)
        assert sigma_psi_deg > 10.0
    if name == "default" and imu_count == 3 and not heading_aid:
        _check_the_scheduled_outage_is_bridged_monotonically(s)


def _check_the_scheduled_outage_is_bridged_monotonically(s) -> None:
    """The 10 s outage from 200 s: bridged in every run, eq. (5) monotone while coasting."""
    reps = scoring.outage_reports(s.t_s, s.gbas_available[None, :].repeat(RUNS, 0), s.vpl_m,
                                  s.val_m, min_duration_s=5.0)  # fmt: skip
    assert len(reps) == RUNS and all(r.bridged for r in reps)
    for rep in reps:
        inside = (s.t_s >= rep.start_s) & (s.t_s < rep.start_s + rep.duration_s)
        assert np.all(np.diff(s.vpl_m[rep.run, inside]) >= 0.0)
        assert np.all(np.diff(s.lpl_m[rep.run, inside]) >= 0.0)
        assert s.vpl_m[rep.run, inside][-1] > s.vpl_m[rep.run, inside][0]


@pytest.mark.slow
def test_the_audits_lateral_mi_is_bounded_through_the_heading_lever_arm_term():
    # The audit of the first build: edve-rwy26-outage30 with one IMU, run 38 had 105 epochs of
    # |lateral error| 4.4-4.5 m above an LPL of 3.9-4.3 m (t ≈ 287-298 s, GBAS available, after
    # the outage). Run 38 flies the same alone (run i is the same whatever the batch).
    sc = _scenario("outage30", 1, False)
    truth = prepare_truth(sc)
    cg, _ = simulate(sc, truth, np.array([38]))
    ant, _ = simulate(sc.with_updates({"integrity": {"protected_point": "antenna"}}), truth,
                      np.array([38]))  # fmt: skip
    w = (cg.t_s >= 284.0) & (cg.t_s <= 298.0)
    assert cg.gbas_available[w].all()
    err_cg = np.abs(cg.err_xtrack_m[0, w])
    # reproduced: the CG is 4.6-4.9 m off track while the antenna, which GBAS fixes, is not
    # (< 0.2 m): the error is the lever arm (5.6 m) turned by a heading error of 66-73°
    # (σ_ψ 15.5°, unobservable on the straight approach)
    assert err_cg.min() > 4.2 and np.abs(ant.err_xtrack_m[0, w]).max() < 0.3
    assert np.degrees(cg.sigma_heading_rad[0, w]).min() > 12.0
    # a PL of the antenna alone (GBAS's LPL, 2.1 m) is MI at the CG in every one of these epochs
    assert np.all(err_cg > ant.lpl_m[0, w])
    # the CG's LPL adds the heading lever-arm bound and holds (measured 9.2-9.7 m ≥ 1.88 |err|)
    assert np.all(cg.lpl_m[0, w] > 1.5 * err_cg)
    assert np.all(cg.lpl_m[0, w] <= cg.lal_m[0, w])  # and the approach stayed usable
