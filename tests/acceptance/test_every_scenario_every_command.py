"""Every shipped scenario under every command that takes one: ``cosim run``, ``cosim report`` of
its directory, ``cosim replay`` of its telemetry log, ``cosim campaign`` at a few runs and
``cosim report`` of the campaign — each squeezed into a few simulated seconds with its events
(outages, IMU faults, GBAS threats, counterfactuals, closed loop) kept."""

from __future__ import annotations

import json

import pytest
from support.scenarios import squeezed

from cosim import cli
from cosim.scenario import load_scenario, scenario_to_toml, shipped_scenarios

MATRIX_S = 12.0  # simulated seconds of each scenario
# one 1 s sweep outage from 6 s and an 8 s free-inertial one, which does not fit after 6 s in a
# 12 s flight and is moved to end with it; two runs per cell in one chunk
CAMPAIGN = {
    "outage_durations_s": [1.0],
    "outage_start_s": 6.0,
    "outage_at_height_m": None,
    "outage_at_distance_m": None,
    "outage_starts_s": None,
    "free_inertial_s": 8.0,
    "runs": 2,
    "chunk_runs": 2,
    "bootstrap_samples": 100,
}


def _json(capsys, argv: list[str]) -> dict:
    status = cli.main([*argv, "--json"])
    out, err = capsys.readouterr()
    assert status == 0, err
    return json.loads(out)


@pytest.mark.slow
@pytest.mark.parametrize("path", shipped_scenarios(), ids=lambda p: p.stem)
def test_every_command_takes_the_scenario(path, tmp_path, capsys):
    sc = squeezed(load_scenario(path), MATRIX_S, CAMPAIGN)
    toml = tmp_path / f"{path.stem}.toml"
    toml.write_text(scenario_to_toml(sc), encoding="utf-8")
    run_dir, campaign_dir = tmp_path / "run", tmp_path / "campaign"

    ran = _json(capsys, ["run", str(toml), "--runs", "2", "--out", str(run_dir), "--no-progress"])
    assert ran["runs"] == 2 and ran["verdict_class"] in ("kept", "unavailable")
    assert _json(capsys, ["report", str(run_dir)])["kind"] == "run"
    replayed = _json(
        capsys,
        [
            "replay",
            str(run_dir / "telemetry.tlog"),
            "--to",
            "udpout:127.0.0.1:9",  # the discard port: nobody listens
            "--speed",
            "inf",
            "--no-progress",
        ],
    )
    assert replayed["packets"] > 0 and replayed["bad_packets"] == 0

    argv = ["campaign", str(toml), "--out", str(campaign_dir), "--workers", "2", "--no-progress"]
    summary = _json(capsys, argv)
    if sc.campaign.study == "threats":  # its own cells: the sweeps' values × configurations
        assert summary["cells"] and summary["claims"]
        assert _json(capsys, ["report", str(campaign_dir)])["kind"] == "campaign"
        return
    cells = summary["cells"]
    n_variants = 1 + len(sc.campaign.counterfactuals)
    assert len(cells) == 2 * len(sc.campaign.configurations) * n_variants
    assert all(c["runs"] == 2 for c in cells.values())
    notes = summary["notes"]
    assert any("free-inertial cells: the 8 s outage starts at 4 s" in n for n in notes)
    if sc.imu.faults:  # the K = 1 configuration flies without a fault on IMU 1
        assert any("flies without the [[imu.faults]] on IMU 1" in n for n in notes)
    assert _json(capsys, ["report", str(campaign_dir)])["kind"] == "campaign"
