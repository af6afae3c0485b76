"""What a run prints, writes and streams says the same thing: one verdict, one heading convention,
the IMU fault detector's events, honest telemetry flags and ratios, tables that do not run
together, the wall time a user waited."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from cosim import cli
from cosim.metrics import Verdict, verdict
from cosim.runner import format_summary
from cosim.study.campaign import format_summary as format_campaign
from cosim.study.figures import draw_run_errors
from cosim.telemetry.replay import tlog_to_frames

# 60 s of short final (7 km to go), a 30 s outage three IMUs cannot bridge within the CAT I
# limits (alerts, no misleading information) and IMU 1's accelerometer stepping 12 mg at 5 s
ALERTS = """
[scenario]
name = "alerts"
duration_s = 60.0

[aircraft]
start_distance_m = 7000.0

[[gbas.outages]]
start_s = 20.0
duration_s = 30.0

[[imu.faults]]
imu = 1
sensor = "accel"
axis = "z"
kind = "step"
start_s = 5.0
magnitude_mg = 12.0
"""


@pytest.fixture(scope="module")
def alerts(tmp_path_factory):
    """``cosim run alerts.toml --runs 2 --strict --json``: its exit status, JSON and directory,
    and the wall time measured from outside."""
    root = tmp_path_factory.mktemp("alerts")
    (root / "alerts.toml").write_text(ALERTS, encoding="utf-8")
    args = [sys.executable, "-m", "cosim", "run", str(root / "alerts.toml"), "--runs", "2"]
    t0 = time.monotonic()
    proc = subprocess.Popen(
        [*args, "--out", str(root / "run"), "--strict", "--no-progress"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    first = proc.stdout.readline()  # printed as soon as the run is done
    waited_s = time.monotonic() - t0
    rest, err = proc.stdout.read(), proc.stderr.read()  # (communicate would skip the buffer)
    return root / "run", proc.wait(600), first + rest, err, waited_s


def test_one_verdict_for_the_line_the_file_and_the_exit_status(alerts):
    out, status, text, err, _ = alerts
    summary = json.loads((out / "summary.json").read_text())
    assert status == 0, err  # --strict: integrity kept (alerts make it unavailable, not unsafe)
    assert summary["verdict_class"] == "unavailable"
    assert summary["integrity_kept"] is True and summary["available"] is False
    assert f"verdict: {summary['verdict']}" in text
    assert summary["verdict"].startswith("integrity kept (no misleading information), but PL > AL")


@pytest.mark.parametrize(
    "counts, want",
    [
        ({"hmi_epochs": 1, "mi_epochs": 1, "alert_epochs": 1}, Verdict.HAZARDOUS),
        ({"hmi_epochs": 0, "mi_epochs": 2, "alert_epochs": 5}, Verdict.MISLEADING),
        ({"hmi_epochs": 0, "mi_epochs": 0, "alert_epochs": 5}, Verdict.UNAVAILABLE),
        ({"hmi_epochs": 0, "mi_epochs": 0, "alert_epochs": 0}, Verdict.KEPT),
    ],
)
def test_the_verdict_classes(counts, want):
    got, line = verdict(counts)
    assert got is want
    assert got.integrity_kept == (want in (Verdict.KEPT, Verdict.UNAVAILABLE))
    assert ("integrity kept" in line) == got.integrity_kept


def test_truth_and_nav_headings_share_one_convention(alerts):
    out = alerts[0]
    truth, nav = pd.read_parquet(out / "truth.parquet"), pd.read_parquet(out / "nav.parquet")
    for yaw in (truth["yaw_deg"], nav["yaw_deg"]):
        assert ((yaw >= 0.0) & (yaw < 360.0)).all()
    # runway 26: a heading of about 262° in both, equal to the navigator's heading error
    assert truth["yaw_deg"].median() == pytest.approx(262.0, abs=5.0)
    run0 = nav[nav["run"] == 0].set_index("t_s")["yaw_deg"]
    at = truth.set_index("t_s")["yaw_deg"].reindex(run0.index, method="nearest")
    assert np.abs(run0 - at).max() < 5.0


def test_the_fdi_events_are_in_the_summary_and_the_printed_table(alerts):
    out, _, text, _, _ = alerts
    (cfg,) = json.loads((out / "summary.json").read_text())["configs"].values()
    assert cfg["fdi_alarm_runs"] == 2 and cfg["excluded_imu_runs"] == {"1": 2}
    assert 5.0 <= cfg["fdi_first_alarm_s"] <= 6.0  # a 10 σ step caught within 1 s
    assert "FDI (K3-aligned): alarm in 2 of 2 run(s)" in text and "IMU 1 in 2 run(s)" in text


def test_the_printed_wall_time_is_the_time_waited(alerts):
    text, waited_s = alerts[2], alerts[4]
    printed_s = float(text.splitlines()[0].rsplit(", ", 1)[1].removesuffix(" s wall"))
    # from the process's start to its first line: only the fork before it and the pipe after
    assert waited_s - 0.75 <= printed_s <= waited_s + 0.05


def test_telemetry_imu_readings_ratios_and_coasting_flags(alerts):
    frames = tlog_to_frames(alerts[0] / "telemetry.tlog")
    imu = frames["HIGHRES_IMU"]
    first = imu.iloc[0]
    assert abs(first["zacc"]) > 5.0  # a real reading (gravity), not zeros at t = 0
    est = frames["ESTIMATOR_STATUS"]
    t = (est["time_usec"] - est["time_usec"].iloc[0]) / 1e6
    assert (est["pos_horiz_ratio"] != est["pos_vert_ratio"]).any()
    coasting = (t > 21.0) & (t < 49.0)
    pred = (est["flags"] & mavlink2.ESTIMATOR_PRED_POS_HORIZ_REL) > 0
    aided = (est["flags"] & mavlink2.ESTIMATOR_POS_HORIZ_REL) > 0
    assert pred[coasting].all() and not aided[coasting].any()
    assert aided[t < 19.0].all() and not pred[t < 19.0].any()


def test_the_printed_tables_never_run_together():
    summary = {
        "scenario": "wide",
        "runs": 2,
        "wall_s": 1.0,
        "verdict": "x",
        "integrity_kept": True,
        "configs": {
            "K12-tetrahedral": {
                "err_h_rms_m": 12345.678,
                "err_v_rms_m": 23456.7,
                "err_v_max_m": 99999.99,
                "vpl_max_m": 123456.7,
                "lpl_max_m": 1234567.8,
                "alert_epochs": 1234567,
                "mi_epochs": 12345,
                "hmi_epochs": 1234,
                "longest_bridged_outage_s": 1234.5,
            }
        },
    }
    head, row = format_summary(summary, None).splitlines()[1:3]
    assert len(row.split()) == 10 and len(head.split("  ")) >= 10


def test_the_campaign_table_and_line_use_one_bridged_criterion():
    cell = {"err_h_rms_m": 1.0, "err_v_rms_m": 1.0, "vpl_max_m": 5.0}
    summary = {
        "scenario": "s",
        "runs": 10,
        "cells": {
            "single.sweep-10s": {**cell, "bridged_vert_fraction": 1.0, "bridged_fraction": 0.0}
        },
        "max_bridged_outage_s": {"1": 10.0},
        "bridged_criterion": "vertical",
        "claims": [],
        "verdict": "v",
    }
    text = format_campaign(summary, None)
    assert "bridged V" in text and "100%" in text
    assert "longest bridged outage (VPL ≤ VAL throughout): K=1: 10 s" in text


def test_the_run_errors_figure_says_how_many_runs_it_shows():
    t = np.arange(5.0)
    nav = pd.DataFrame(
        {
            "run": np.repeat(np.arange(25), t.size),
            "t_s": np.tile(t, 25),
            "gbas_available": True,
            **{f"{q}_{a}_m": 0.1 for q in ("err", "sigma") for a in "ned"},
        }
    )
    fig = draw_run_errors(nav)
    assert fig.axes[0].get_title() == "navigation error, first 20 of 25 runs (grey: outages)"


def test_strict_exits_1_only_without_integrity(alerts, monkeypatch, capsys):
    from cosim import metrics, runner

    monkeypatch.setattr(runner, "verdict", lambda cfg: (Verdict.MISLEADING, "MISLEADING: x"))
    assert metrics.verdict is not runner.verdict
    scenario = alerts[0].parent / "alerts.toml"
    args = ["run", str(scenario), "--out", str(alerts[0].parent / "mi"), "--no-progress"]
    assert cli.main([*args, "--strict"]) == 1
    assert "VERDICT: MISLEADING: x" in capsys.readouterr().out
