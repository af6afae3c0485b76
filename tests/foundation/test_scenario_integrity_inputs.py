"""Bad input of the integrity options: heading aid, counterfactuals, the paper's conventions.

Each is refused with one line naming the file, the field, the value and what is allowed; at the
command line with exit status 2 and nothing written (``test_cli_refuses_...``).
"""

import subprocess
import sys
from pathlib import Path

import pytest

from cosim.conventions import COUNTERFACTUALS, PAPER_CONVENTIONS, paper_overrides
from cosim.errors import InputError
from cosim.scenario import Scenario, load_scenario

BAD = [
    (
        "[navigator]\nheading_aid_sigma_deg = 0\n",
        ["bad.toml", "navigator.heading_aid_sigma_deg = 0", "greater than 0"],
    ),
    (
        "[navigator]\nheading_aid_sigma_deg = -2\nheading_aid_rate_hz = 1\n",
        ["navigator.heading_aid_sigma_deg = -2", "greater than 0"],
    ),
    (
        "[navigator]\nheading_aid_rate_hz = 3\n",
        ["navigator.heading_aid_rate_hz = 3", "must divide imu.rate_hz = 100", "or be 0 (off)"],
    ),
    (
        "[imu]\nrate_hz = 200\n[navigator]\nheading_aid_rate_hz = 30\n",
        ["navigator.heading_aid_rate_hz = 30", "must divide imu.rate_hz = 200"],
    ),
    (
        "[campaign]\ncounterfactuals = ['perfect-gbas', 'no-wind']\n",
        [
            "campaign.counterfactuals",
            "counterfactuals[1] = 'no-wind' is not a counterfactual",
            "perfect-gbas",
        ],
    ),
    (
        "[campaign]\ncounterfactuals = ['no-lever-arm', 'no-lever-arm']\n",
        ["campaign.counterfactuals", "must not repeat"],
    ),
    (
        "[integrity]\npaper_conventions = true\nmethod = 'ekf'\n",
        ["integrity.method = 'ekf' contradicts the paper's 'analytic'", "allowed: 'analytic'"],
    ),
    (
        "[integrity]\npaper_conventions = true\n[imu.accel]\ngm_sigma_mg = 1.2\n",
        ["imu.accel.gm_sigma_mg = 1.2 contradicts the paper's 2.4", "Table I"],
    ),
    (
        "[integrity]\npaper_conventions = true\nalert_limits = 'cat1'\n",
        ["integrity.alert_limits = 'cat1' contradicts", "allowed: 'fixed'"],
    ),
]


@pytest.mark.parametrize("text, expected", BAD)
def test_bad_integrity_input_is_one_clear_line(tmp_path: Path, text: str, expected: list[str]):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(InputError) as exc:
        load_scenario(p)
    msg = str(exc.value)
    assert "\n" not in msg, msg
    for part in expected:
        assert part in msg, msg


@pytest.mark.parametrize(
    "case, command", [(0, "run"), (2, "campaign"), (4, "campaign"), (6, "run")]
)
def test_cli_refuses_bad_integrity_input_with_status_2(tmp_path: Path, case: int, command: str):
    text, expected = BAD[case]
    p = tmp_path / "bad.toml"
    p.write_text(text)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    (out_dir / "kept.txt").write_text("earlier result")
    out = subprocess.run(
        [sys.executable, "-m", "cosim", command, str(p), "--out", str(out_dir / command)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2, out.stderr
    lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in out.stderr, out.stderr
    assert all(part in lines[0] for part in expected[1:]), lines[0]
    assert not (out_dir / command).exists()  # nothing written
    assert (out_dir / "kept.txt").read_text() == "earlier result"  # nothing lost


def test_paper_conventions_fill_the_keys_left_out():
    sc = Scenario.model_validate({"integrity": {"paper_conventions": True}})
    assert sc.imu.accel.gm_sigma_mg == 2.4 and sc.integrity.method == "analytic"
    assert sc.integrity.analytic_seed == "paper-literal"
    assert sc.integrity.sigma_b1_reading == "diffusion"
    assert (sc.integrity.alert_limits, sc.integrity.val_m) == ("fixed", 10.0)
    assert (sc.gbas.gad, sc.gbas.aad) == ("A", "A")
    # an explicit value equal to the paper's is accepted, and the dump round-trips
    again = Scenario.model_validate(sc.model_dump())
    assert again == sc
    assert len(PAPER_CONVENTIONS) == len({c.key for c in PAPER_CONVENTIONS})


def test_every_counterfactual_is_a_valid_change_of_the_default():
    base = Scenario()
    for name, cf in COUNTERFACTUALS.items():
        assert base.with_updates(cf.updates) is not None, name
    # the paper-conventions counterfactual is the same table as paper_conventions = true
    via_flag = Scenario.model_validate({"integrity": {"paper_conventions": True}})
    assert base.with_updates(paper_overrides()) == via_flag


def test_with_updates_merges_nested_tables():
    sc = Scenario().with_updates({"imu": {"accel": {"gm_sigma_mg": 2.4}}})
    assert sc.imu.accel.gm_sigma_mg == 2.4
    assert sc.imu.accel.noise_density_mg_rthz == Scenario().imu.accel.noise_density_mg_rthz
    assert sc.imu.gyro == Scenario().imu.gyro
