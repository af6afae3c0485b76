"""``scenarios/edve-rwy26-paper.toml`` at reduced size: the paper's bridged outages reproduced,
every PL method's MI counts in the claims table and the report, and the table "why the paper's
number differs" with a measured row per claim.

The full campaign (100 runs, 7 durations, 6 counterfactuals) is run outside CI; its numbers are
in docs/paper-conventions.md. Here: 10 runs, outages of 5, 10 and 15 s (no free-inertial cell),
two counterfactuals.
"""

from __future__ import annotations

import html
import json
import math
from pathlib import Path
from types import SimpleNamespace

import pytest

import cosim
from cosim.study.campaign import read_campaign, run_campaign

RUNS = 10
PAPER = Path(__file__).parents[2] / "scenarios" / "edve-rwy26-paper.toml"
COUNTERFACTUALS = ["stationary-sigma-b1", "heading-aid"]


@pytest.fixture(scope="module")
def paper(tmp_path_factory: pytest.TempPathFactory):
    sc = cosim.load_scenario(
        PAPER,
        **{
            "campaign.runs": RUNS,
            "campaign.chunk_runs": RUNS,
            "campaign.outage_durations_s": [5.0, 10.0, 15.0],
            "campaign.free_inertial_s": 0.0,
            "campaign.counterfactuals": COUNTERFACTUALS,
            "campaign.bootstrap_samples": 500,
        },
    )
    out = tmp_path_factory.mktemp("paper") / "campaign"
    summary = run_campaign(sc, out, workers=2)
    html = (out / "report" / "report.html").read_text(encoding="utf-8")
    return SimpleNamespace(summary=summary, html=html, out=out)


@pytest.mark.slow
def test_the_paper_conventions_bridge_10_s_with_three_imus_and_5_s_with_one(paper):
    # The eq. (5) VPL of the paper's literal seed depends on a run only through the GBAS σ_vert
    # of the last fix (the satellite geometry every run shares): at full size (100 runs) its
    # coast maximum spreads by ≤ 0.3 m over the runs, while it is 1.7 m or more away from the
    # 10 m VAL at every duration (K = 1: 5.3 m at 5 s, 11.7 m at 10 s; K = 3: 7.8 m at 10 s,
    # 16.7 m at 15 s). Every bridged fraction is therefore exactly 0 or 1, and 10 runs give the
    # full-size answer.
    s = paper.summary
    assert s["max_bridged_outage_s"] == {"1": 5.0, "3": 10.0}
    for conf, m in s["max_bridged"]["vertical"].items():
        assert set(m["bridged_fraction"].values()) <= {0.0, 1.0}, (conf, m)
    rows = {c["id"]: c for c in s["claims"]}
    for k in (1, 3):
        assert rows[f"bridged-vertical-k{k}"]["agrees"], rows[f"bridged-vertical-k{k}"]


@pytest.mark.slow
def test_every_pl_method_has_its_mi_counts_in_the_claims_table_and_the_report(paper):
    s = paper.summary
    rows = {c["id"]: c for c in s["claims"]}
    for cid, method in (
        ("integrity-ekf", "ekf"),
        ("integrity-analytic-paper", "analytic_paper"),
        ("integrity-analytic-ekf", "analytic_ekf"),
    ):
        c = rows[cid]
        m = s["integrity_by_method"][method]
        assert isinstance(c["mi_epochs"], int) and isinstance(c["mi_epochs_all"], int)
        assert (c["mi_epochs"], c["mi_epochs_all"]) == (m["mi_epochs"], m["mi_epochs_all"])
        assert m["coast_epochs"] > 0 and m["runs"] == 2 * 3 * RUNS  # 2 configurations × 3 outages
        assert html.escape(c["claim"]) in paper.html
    # the chosen method (analytic, literal seed) is the plain integrity row
    assert rows["integrity"]["mi_epochs"] == rows["integrity-analytic-paper"]["mi_epochs"]
    assert "MI epochs (coasting)" in paper.html


@pytest.mark.slow
def test_every_claim_has_its_explanation_row_with_measured_values_and_intervals(paper):
    s = paper.summary
    variants = ["baseline", *COUNTERFACTUALS]
    assert list(s["variants"]) == variants
    assert [r["id"] for r in s["explanations"]] == [c["id"] for c in s["claims"]]
    for row in s["explanations"]:
        assert set(row["values"]) == set(variants), row["id"]
        for v, x in row["values"].items():
            lo, hi = x["ci95"]
            assert math.isfinite(x["measured"]) and lo <= hi, (row["id"], v, x)
        assert html.escape(row["claim"]) in paper.html
    assert "Why the paper's number differs" in paper.html
    # The counterfactual measures the convention: σ_b1 read as the stationary std is 7.1x
    # smaller than eq. (7)'s diffusion reading, so the same VPL bridges longer (full size:
    # 25 s with three IMUs and 15 s with one, against 10 s and 5 s).
    bridged = {r["id"]: r["values"] for r in s["explanations"]}
    for k, paper_s in ((3, 10.0), (1, 5.0)):
        x = bridged[f"bridged-vertical-k{k}"]
        assert x["baseline"]["measured"] == paper_s
        assert x["stationary-sigma-b1"]["measured"] > paper_s
    # the summary on disk is what the run returned
    on_disk = json.loads((paper.out / "summary.json").read_text())
    assert on_disk["explanations"] == s["explanations"]


@pytest.mark.slow
def test_the_report_shows_the_heading_sigma_and_lateral_pl_with_and_without_the_aid(paper):
    assert "Heading σ and lateral PL with and without the heading aid" in paper.html
    df = read_campaign(paper.out)["campaign"]
    g = df.groupby("variant")[["sigma_heading_max_deg", "lpl_mean_m"]].mean()
    # the AHRS heading (2° at 1 Hz) holds σ_ψ below 1° (stress set: 0.6-0.8°); without it the
    # heading drifts on the gyro bias, and the CG's LPL carries the larger lever-arm term
    # (measured, K = 3 / K = 1: σ_ψ max 0.66 / 0.80° with the aid, 8.4 / 14.0° without; mean
    # LPL 3.8 / 4.0 m against 5.7 / 7.1 m)
    assert g.loc["heading-aid", "sigma_heading_max_deg"] < 1.0
    assert (
        g.loc["baseline", "sigma_heading_max_deg"]
        > 3.0 * g.loc["heading-aid", "sigma_heading_max_deg"]
    )
    assert g.loc["heading-aid", "lpl_mean_m"] < g.loc["baseline", "lpl_mean_m"]
