"""`cosim run` on the default scenario, end to end, as a new user runs it (docs/contracts.md)."""

import json
import subprocess
import sys

import pandas as pd
import pytest
from pymavlink import mavutil
from support.contract import CONFIG_KEYS, GBAS_COLUMNS, NAV_COLUMNS, RUN_KEYS, TRUTH_COLUMNS


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "edve"
    proc = subprocess.run(
        [sys.executable, "-m", "cosim", "run", "--out", str(out), "--json"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    return out, json.loads(proc.stdout)


@pytest.mark.slow
def test_default_scenario_keeps_integrity(default_run):
    out, summary = default_run
    assert RUN_KEYS <= summary.keys()
    (cfg,) = summary["configs"].values()
    assert CONFIG_KEYS <= cfg.keys()
    assert cfg["imu_count"] == 3
    # the default approach: 10 s outage bridged by three IMUs, no misleading information
    assert cfg["mi_epochs"] == 0 and cfg["hmi_epochs"] == 0 and cfg["alert_epochs"] == 0
    assert cfg["longest_bridged_outage_s"] >= 10.0
    assert summary["verdict"].startswith("approach flown, integrity kept")
    assert json.loads((out / "summary.json").read_text()) == summary


@pytest.mark.slow
def test_run_directory_matches_the_contract(default_run):
    out, _ = default_run
    assert (
        list(pd.read_parquet(out / "truth.parquet").columns[: len(TRUTH_COLUMNS)]) == TRUTH_COLUMNS
    )
    assert list(pd.read_parquet(out / "gbas.parquet").columns[: len(GBAS_COLUMNS)]) == GBAS_COLUMNS
    nav = pd.read_parquet(out / "nav.parquet")
    assert list(nav.columns[: len(NAV_COLUMNS)]) == NAV_COLUMNS
    assert (out / "scenario.toml").is_file() and (out / "telemetry.tlog").stat().st_size > 0
    # data only: the figures and report.html come from `cosim report DIR` (README, outputs)
    assert not (out / "report").exists() and not list(out.glob("*.png"))
    # the outage is in the table: 10 s without a fix starting at 200 s
    out_rows = nav[~nav["gbas_available"]]
    assert out_rows["t_s"].min() == pytest.approx(200.0) and out_rows["t_s"].max() == pytest.approx(
        209.9
    )


@pytest.mark.slow
def test_telemetry_matches_the_tables(default_run):
    out, _ = default_run
    nav = pd.read_parquet(out / "nav.parquet")
    log = mavutil.mavlink_connection(str(out / "telemetry.tlog"), dialect="common")
    pos, vpl = [], []
    while (m := log.recv_match(type=["GLOBAL_POSITION_INT", "NAMED_VALUE_FLOAT"])) is not None:
        if m.get_type() == "GLOBAL_POSITION_INT":
            pos.append((m.time_boot_ms / 1000.0, m.lat / 1e7, m.lon / 1e7))
        elif m.name == "VPL":
            vpl.append((m.time_boot_ms / 1000.0, m.value))
    assert len(pos) == len(nav)  # 10 Hz, one per navigator epoch
    t, lat, lon = map(list, zip(*pos, strict=True))
    assert max(abs(a - b) for a, b in zip(lat, nav["lat_deg"], strict=True)) <= 1e-7  # degE7
    assert max(abs(a - b) for a, b in zip(lon, nav["lon_deg"], strict=True)) <= 1e-7
    by_t = nav.set_index("t_s")["vpl_m"]
    for t_s, v in vpl[1:]:
        assert v == pytest.approx(by_t.loc[round(t_s, 1)], rel=1e-6)  # float32 on the wire
