"""Scoring against the truth: classes, counts, bridged outages, the Stanford diagram."""

from __future__ import annotations

import numpy as np
import pytest
from support.scoring import longest_bridged_outage_s

from cosim.nav import scoring


def test_scoring_counts_constructed_cases_exactly() -> None:
    C = scoring.IntegrityClass
    #            nominal  MI    HMI   unavail  unavail(NaN)  lat-MI  lat-unavail+vert-HMI
    err_v = np.array([1.0, 6.0, 12.0, 3.0, 0.0, 1.0, 30.0])
    vpl = np.array([5.0, 5.0, 5.0, 11.0, np.nan, 5.0, 5.0])
    err_l = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 20.0, 1.0])
    lpl = np.array([15.0, 15.0, 15.0, 15.0, 15.0, 15.0, 45.0])
    s = scoring.score_epochs(err_v, err_l, vpl, lpl, 10.0, 40.0)
    expect = [
        C.NOMINAL,
        C.MISLEADING,
        C.HAZARDOUS,
        C.UNAVAILABLE,
        C.UNAVAILABLE,
        C.MISLEADING,
        C.UNAVAILABLE,
    ]
    assert s.code.tolist() == [int(c) for c in expect]
    assert s.counts == scoring.ScoreCounts(
        epochs=7, nominal=1, misleading=2, hazardous=1, unavailable=3
    )
    assert s.counts.mi_epochs == 3 and s.counts.availability == pytest.approx(4 / 7)
    assert s.vert_code[6] == C.HAZARDOUS and s.lat_code[6] == C.UNAVAILABLE
    # the sign of the error does not matter; |err| = PL is not misleading
    assert scoring.classify_epochs([-6.0, 5.0], 5.0, 10.0).tolist() == [C.MISLEADING, C.NOMINAL]


def test_outages_bridged_and_time_to_alert() -> None:
    t = np.arange(0.0, 60.0, 0.5)
    avail = np.ones((3, t.size), bool)
    avail[:, (t >= 10) & (t < 20)] = False  # a 10 s outage in every run
    avail[:, (t >= 40) & (t < 45)] = False  # a 5 s outage
    vpl = np.full((3, t.size), 4.0)
    vpl[1, (t >= 13) & (t < 20)] = 12.0  # run 1 alerts 3 s into the first outage
    vpl[2, (t >= 44) & (t < 45)] = 12.0  # run 2 alerts 4 s into the second
    reps = scoring.outage_reports(t, avail, vpl, 10.0)
    assert [(r.run, r.start_s, r.duration_s, r.bridged) for r in reps] == [
        (0, 10.0, 10.0, True),
        (0, 40.0, 5.0, True),
        (1, 10.0, 10.0, False),
        (1, 40.0, 5.0, True),
        (2, 10.0, 10.0, True),
        (2, 40.0, 5.0, False),
    ]
    assert reps[2].time_to_alert_s == 3.0 and reps[5].time_to_alert_s == 4.0
    assert np.isnan(reps[0].time_to_alert_s)
    np.testing.assert_array_equal(longest_bridged_outage_s(t, avail, vpl, 10.0), [10.0, 5.0, 10.0])
    lpl = np.full((3, t.size), 50.0)  # the lateral limit breaks every outage
    np.testing.assert_array_equal(longest_bridged_outage_s(t, avail, vpl, 10.0, lpl, 40.0), 0.0)
    assert len(scoring.outage_reports(t, avail, vpl, 10.0, min_duration_s=6.0)) == 3


def test_stanford_histogram_and_plot(tmp_path) -> None:
    err = np.array([0.1, 0.5, 1.5, 0.2, 5.0, np.nan])
    pl = np.array([0.5, 0.2, 0.5, 1.5, 9.0, 0.3])
    h = scoring.stanford_histogram(err * 10.0, pl * 10.0, 10.0, bins=20)  # normalised by AL = 10 m
    assert h.counts.sum() == 5 and h.normalised  # NaN dropped, beyond 2 AL clipped into the edge
    i = np.searchsorted(h.pl_edges, 0.2, side="right") - 1
    j = np.searchsorted(h.err_edges, 0.5, side="right") - 1
    assert h.counts[i, j] == 1  # the MI epoch
    assert h.counts[-1, -1] == 1
    raw = scoring.stanford_histogram(err, pl, bins=10)
    assert raw.counts.sum() == 5 and not raw.normalised
    out = scoring.plot_stanford(h, tmp_path / "stanford.png", "test")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
