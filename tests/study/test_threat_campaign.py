"""The threat campaign (scenarios/edve-rwy26-threats.toml) at a reduced grid: its cells, what they
keep, the smallest fault detected in time, HMI with and without the INS monitor, the report's
"beyond the paper" section, and its bad inputs."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import cosim
from cosim.errors import InputError
from cosim.study.threats import clopper_pearson, plan_threat_cells, smallest_detected

RUNS = 10


@pytest.fixture(scope="module")
def reduced(tmp_path_factory):
    """The shipped campaign at two ramps and two gradients, K = 1 and K = 3, 10 runs."""
    sc = cosim.load_scenario("edve-rwy26-threats")
    ramp, iono = (s.model_dump() for s in sc.campaign.threat_sweeps)
    small = sc.with_updates(
        {
            "campaign": {
                "runs": RUNS,
                "chunk_runs": RUNS,
                "threat_sweeps": [
                    {**ramp, "values": [0.05, 1.0]},
                    {**iono, "values": [400.0, 2400.0]},
                ],
            },
        }
    )
    out = tmp_path_factory.mktemp("threats")
    return small, out, cosim.campaign(small, out=out, progress=False)


def test_the_cells_are_configurations_by_values_by_monitor(reduced):
    sc, out, result = reduced
    cells = plan_threat_cells(sc)
    assert len(cells) == 2 * (2 + 2) * 2 == len(result.summary["cells"])
    assert len({c.cell_id for c in cells}) == len(cells)
    runs = result.runs
    assert len(runs) == len(cells) * RUNS
    assert set(runs.groupby(["configuration", "sweep", "value", "monitor"]).size()) == {RUNS}
    manifest = json.loads((out / "manifest.json").read_text(encoding="utf-8"))
    assert manifest["status"] == "complete" and manifest["cells"] == [c.cell_id for c in cells]


def test_resume_keeps_every_finished_chunk_and_gives_the_same_summary(reduced):
    sc, out, result = reduced
    parts = sorted((out / "parts").glob("*/*.runs.parquet"))
    assert len(parts) == len(plan_threat_cells(sc))  # one chunk of 10 runs per cell
    stamps = [p.stat().st_mtime_ns for p in parts]
    again = cosim.campaign(sc, out=out, resume=True, progress=False)
    assert [p.stat().st_mtime_ns for p in parts] == stamps  # nothing simulated again
    assert again.summary["cells"] == result.summary["cells"]
    assert again.summary["claims"] == result.summary["claims"]


def test_resume_recomputes_a_damaged_part_and_gives_the_same_summary(reduced):
    # the outage campaign's trust rule (tests/study/test_campaign_directory.py) holds here too:
    # a part whose bytes differ from the manifest's checksum is computed again, the rest is kept
    sc, out, result = reduced
    parts = sorted((out / "parts").glob("*/*.runs.parquet"))
    damaged, kept = parts[0], parts[1:]
    data = bytearray(damaged.read_bytes())
    data[len(data) // 2] ^= 0xFF
    damaged.write_bytes(bytes(data))
    stamps = [p.stat().st_mtime_ns for p in kept]
    again = cosim.campaign(sc, out=out, resume=True, progress=False)
    assert [p.stat().st_mtime_ns for p in kept] == stamps
    assert damaged.read_bytes() != bytes(data)  # written again
    assert again.summary["cells"] == result.summary["cells"]
    assert json.loads((out / "manifest.json").read_text())["status"] == "complete"


def test_a_fast_ramp_is_caught_and_a_slow_one_is_not(reduced):
    # 1 m/s on the highest satellite: the fix passes the VAL 32 s after the onset. With the
    # monitor every run detects it 0.5 s after the onset, long before, and no epoch is HMI;
    # without it all 10 runs are HMI. 0.05 m/s passes the VAL after 178 s: the filter absorbs
    # the slow ramp into its velocity and bias states, the monitor never alarms, and every run
    # is HMI with or without it (the full campaign: < 0.2 m/s is missed for K = 1 and K = 3).
    _, _, result = reduced
    cells = result.summary["cells"]
    for k in ("single", "orthogonal-3"):
        on, off = cells[f"{k}.ramp-1.monitor"], cells[f"{k}.ramp-1.no-monitor"]
        assert on["detected_before_al"]["k"] == RUNS and on["hmi_runs"]["k"] == 0
        assert on["time_to_detect_s"]["p95"] <= 1.0
        assert off["hmi_runs"]["k"] == RUNS and off["detected"]["k"] == 0  # no monitor, no alarm
        slow = cells[f"{k}.ramp-0.05.monitor"]
        assert slow["fix_reached_al"]["k"] == RUNS and slow["detected"]["k"] == 0
        assert slow["hmi_runs"]["k"] == RUNS


def test_an_iono_front_beyond_the_threat_model_is_caught_by_the_monitor(reduced):
    # 2400 mm/km (vertical; six times the CONUS bound) sweeping over the ground station: the
    # fix passes the VAL 172 s after the threat's start; without the monitor 8 (K = 1) and 6
    # (K = 3) of 10 runs are HMI, with it none (detected 12-14 s after the start, as the error
    # grows). 400 mm/km (within the threat model) stays within 0.48 of the VAL: harmless.
    _, _, result = reduced
    cells = result.summary["cells"]
    for k, hmi_without in (("single", 8), ("orthogonal-3", 6)):
        off, on = cells[f"{k}.iono-2400.no-monitor"], cells[f"{k}.iono-2400.monitor"]
        assert off["fix_reached_al"]["k"] == RUNS and off["hmi_runs"]["k"] == hmi_without
        assert on["detected_before_al"]["k"] == RUNS and on["hmi_runs"]["k"] == 0
        harmless = cells[f"{k}.iono-400.no-monitor"]
        assert harmless["fix_reached_al"]["k"] == 0 and harmless["hmi_runs"]["k"] == 0


def test_the_report_has_the_beyond_the_paper_section_and_a_figure_per_configuration(reduced):
    _, out, result = reduced
    page = (out / "report" / "report.html").read_text(encoding="utf-8")
    assert "Beyond the paper" in page
    names = sorted(p.name for p in (out / "report").glob("*.png"))
    assert names == sorted(
        f"threat-{s}-{c}.png" for s in ("ramp", "iono") for c in ("single", "orthogonal-3")
    )
    claims = result.claims
    assert (claims["section"] == "beyond the paper").all() and len(claims) == 2 * (2 + 1 + 2)
    assert "threat campaign" in str(result) and "verdict" in str(result)


def test_clopper_pearson_against_closed_forms():
    # k = 0: the upper bound solves (1 - p)^n = 0.025; k = n: the lower bound p^n = 0.025
    lo, hi = clopper_pearson(0, 200)
    assert lo == 0.0 and math.isclose(hi, 1.0 - 0.025 ** (1 / 200), rel_tol=1e-9)
    lo, hi = clopper_pearson(200, 200)
    assert hi == 1.0 and math.isclose(lo, 0.025 ** (1 / 200), rel_tol=1e-9)
    lo, hi = clopper_pearson(5, 10)  # symmetric about 1/2
    assert math.isclose(lo, 1.0 - hi, rel_tol=1e-12)


def test_smallest_detected_interpolates_the_crossing_in_log_value():
    def cell(v, k, n=100):
        lo, hi = clopper_pearson(k, n)
        return {"value": v, "detected_before_al": {"rate": k / n, "ci95": [lo, hi]}}

    out = smallest_detected([cell(0.1, 0), cell(0.2, 90), cell(0.4, 100)])
    want = math.exp(math.log(0.2) + (0.95 - 0.9) / (1.0 - 0.9) * (math.log(0.4) - math.log(0.2)))
    assert math.isclose(out["value"], want, rel_tol=1e-12)
    lo, hi = out["ci95"]
    assert 0.1 < lo < out["value"] < hi <= 0.4
    assert smallest_detected([cell(0.1, 10), cell(0.2, 50)])["value"] is None  # beyond the grid
    assert np.isclose(smallest_detected([cell(0.1, 99), cell(0.2, 100)])["value"], 0.1)


_SWEEP = '[campaign]\nstudy = "threats"\n[[campaign.threat_sweeps]]\nname = "r"\n'


@pytest.mark.parametrize(
    "body, words",
    [
        ('[campaign]\nstudy = "threats"\n', "study = 'threats' needs [[campaign.threat_sweeps]]"),
        (
            _SWEEP + 'parameter = "ramp_mps"\nvalues = [0.1, 0.05]\n'
            'kind = "ranging"\nsatellite = 10\nstart_s = 10.0\n',
            "campaign.threat_sweeps[0].values = [0.1, 0.05]: must be a non-empty, increasing list",
        ),
        (
            _SWEEP + 'parameter = "gradient_mm_per_km"\nvalues = [100.0]\n'
            'kind = "iono-front"\nfront_speed_mps = 0.0\nfront_direction_deg = 90.0\nstart_s = 10.0\n',
            "values[0] = 100: front_speed_mps: Input should be greater than 0",
        ),
        (
            _SWEEP + 'parameter = "ramp_mps"\nvalues = [0.1]\n'
            'kind = "ranging"\nsatellite = 10\nstart_s = 10.0\nramp_mps = 1.0\n',
            "ramp_mps: the swept key goes in values only",
        ),
        (
            _SWEEP + 'parameter = "gradient"\nvalues = [0.1]\n'
            'kind = "ranging"\nsatellite = 10\nstart_s = 10.0\n',
            "campaign.threat_sweeps[0].parameter",
        ),
    ],
)
def test_a_bad_threat_sweep_is_one_clear_line(tmp_path, body, words):
    p = tmp_path / "bad.toml"
    p.write_text(body, encoding="utf-8")
    with pytest.raises(InputError) as err:
        cosim.load_scenario(p)
    msg = str(err.value)
    assert words in msg and "\n" not in msg and err.value.exit_status == 2, msg


def test_a_swept_threat_outside_the_scenario_names_the_cell(tmp_path):
    sc = cosim.load_scenario("edve-rwy26-threats")
    ramp = sc.campaign.threat_sweeps[0].model_dump()
    late = sc.with_updates({"campaign": {"threat_sweeps": [{**ramp, "start_s": 400.0}]}})
    with pytest.raises(
        InputError, match=r"campaign cell single\.ramp-0\.05\.no-monitor: .*start_s = 400"
    ):
        cosim.campaign(late, out=tmp_path / "c", progress=False)
    assert not (tmp_path / "c").exists()
