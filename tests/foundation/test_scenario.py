"""Scenario validation: every shipped file loads; every bad input gets one clear message."""

import importlib.resources
import tomllib
from pathlib import Path

import pytest

from cosim import scenario as scenario_mod
from cosim.errors import CosimError, InputError
from cosim.scenario import (
    Scenario,
    default_scenario,
    load_scenario,
    scenario_dir,
    scenario_to_toml,
    shipped_scenarios,
    validate_scenario,
)

ROOT = Path(__file__).resolve().parents[2]


def test_every_shipped_scenario_loads_and_round_trips():
    paths = shipped_scenarios()
    assert any(p.stem == "edve-rwy26" for p in paths)
    for p in paths:
        sc = load_scenario(p)
        assert validate_scenario(tomllib.loads(scenario_to_toml(sc))) == sc


def test_default_scenario_is_the_paper_setup():
    sc = default_scenario()
    assert sc.imu.count == 3 and sc.imu.mounting == "aligned"
    assert sc.imu.accel.gm_sigma_mg == 1.2 and sc.imu.accel.gm_tau_s == 100.0
    assert sc.imu.gyro.gm_sigma_dph == 360.0 and sc.imu.gyro.gm_tau_s == 300.0
    assert sc.gbas.reference_receivers == 3 and sc.gbas.gad == "B" and sc.gbas.mask_deg == 5.0
    assert [o.duration_s for o in sc.gbas.outages] == [10.0]
    assert sc.approach.ltp_lat_deg == 52.320297 and sc.approach.fasval_m == 10.0


def test_builtin_defaults_are_the_default_file():
    # one source: a key left out of any scenario takes the value the default file spells out
    assert Scenario() == default_scenario()
    assert (
        Scenario().model_dump()
        == validate_scenario(
            tomllib.loads((ROOT / "scenarios" / "edve-rwy26.toml").read_text(encoding="utf-8"))
        ).model_dump()
    )


def test_left_out_outages_are_the_default_ones_given_ones_replace_them(tmp_path):
    only_imu = load_scenario(_write(tmp_path, "[imu]\ncount = 1\n"))
    assert only_imu == default_scenario().with_updates({"imu": {"count": 1}})
    assert [(o.start_s, o.duration_s) for o in only_imu.gbas.outages] == [(200.0, 10.0)]
    own = load_scenario(_write(tmp_path, "[[gbas.outages]]\nstart_s = 50.0\nduration_s = 5.0\n"))
    assert [(o.start_s, o.duration_s) for o in own.gbas.outages] == [(50.0, 5.0)]  # not appended
    assert load_scenario(_write(tmp_path, "[gbas]\noutages = []\n")).gbas.outages == []


def test_shipped_scenarios_are_read_from_the_package():
    assert scenario_dir() == importlib.resources.files("cosim") / "scenarios"
    # in a checkout the package's scenarios are the top-level ones users browse: one copy
    link = ROOT / "cosim" / "scenarios"
    assert link.is_symlink() and link.resolve() == (ROOT / "scenarios").resolve()
    assert [p.name for p in shipped_scenarios()][0] == "edve-rwy26.toml"
    assert sorted(p.name for p in shipped_scenarios()) == sorted(
        p.name for p in (ROOT / "scenarios").glob("*.toml")
    )


def test_a_package_without_its_scenarios_is_an_error(tmp_path, monkeypatch):
    (tmp_path / "scenarios").mkdir()
    monkeypatch.setattr(scenario_mod.importlib.resources, "files", lambda _: tmp_path)
    for call in (default_scenario, shipped_scenarios, lambda: load_scenario("edve-rwy26")):
        with pytest.raises(CosimError, match="no shipped scenarios.*edve-rwy26.toml"):
            call()


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    "text, expected",
    [
        ("[scenario]\nduration_s = 300\nseed = \n", ["bad.toml", "TOML syntax error", "line 3"]),
        ("[scenario]\nduraton_s = 30\n", ["scenario.duraton_s", "did you mean 'duration_s'"]),
        ("[gbas]\nmask_dg = 5\n", ["gbas.mask_dg", "did you mean 'mask_deg'"]),
        (
            "[scenario]\nduration_s = 'long'\n",
            ["scenario.duration_s", "'long'", "must be a number"],
        ),
        # strict types: no number from text, no count from a flag, no flag from a number
        ("[imu]\ncount = '3'\n", ["imu.count = '3'", "must be a whole number"]),
        ("[imu]\ncount = true\n", ["imu.count = True", "must be a whole number"]),
        ("[fusion]\nfdi = 1\n", ["fusion.fdi = 1", "must be true or false"]),
        ("[scenario]\nduration_s = nan\n", ["scenario.duration_s = nan", "finite number"]),
        ("[imu.accel]\ngm_sigma_mg = inf\n", ["bad.toml", "imu.accel.gm_sigma_mg = inf"]),
        # inputs that mean nothing: a fault after the flight, IMU telemetry faster than the IMU
        (
            "[[imu.faults]]\nimu = 0\nsensor = 'gyro'\naxis = 'x'\nkind = 'stuck'\nstart_s = 400.0\n",
            ["imu.faults[0].start_s = 400: the flight ends first", "< scenario.duration_s = 300 s"],
        ),
        (
            "[telemetry]\nhighres_imu_hz = 200.0\n",
            ["highres_imu_hz = 200", "0 … imu.rate_hz = 100"],
        ),
        ("[scenario]\nduration_s = -5\n", ["scenario.duration_s = -5", "greater than 0"]),
        ("[gbas]\nmask_deg = 45\n", ["gbas.mask_deg = 45", "less than or equal to 30"]),
        ("[gbas]\nmask_deg = -1\n", ["gbas.mask_deg = -1", "greater than or equal to 0"]),
        ("[gbas]\ngad = 'D'\n", ["gbas.gad = 'D'", "'A', 'B' or 'C'"]),
        ("[gbas]\naad = 'C'\n", ["gbas.aad = 'C'", "'A' or 'B'"]),
        (
            "[gbas]\nreference_receivers = 5\n",
            ["gbas.reference_receivers = 5", "less than or equal to 4"],
        ),
        (
            "[gbas]\nreference_receivers = 1\n",
            ["gbas.reference_receivers = 1", "greater than or equal to 2"],
        ),
        (
            "[[gbas.outages]]\nstart_s = 10\nduration_s = 10\n[[gbas.outages]]\nstart_s = 15\nduration_s = 5\n",
            ["gbas.outages", "overlap"],
        ),
        (
            "[[gbas.outages]]\nstart_s = 295\nduration_s = 10\n",
            ["gbas.outages", "ends after scenario.duration_s"],
        ),
        ("[[gbas.outages]]\nduration_s = 10\n", ["exactly one of start_s"]),
        ("[imu]\ncount = 0\n", ["imu.count = 0", "greater than or equal to 1"]),
        ("[imu.gyro]\ngm_tau_s = -3\n", ["imu.gyro.gm_tau_s = -3", "greater than 0"]),
        ("[imu.accel]\ngm_sigma_mg = -1\n", ["imu.accel.gm_sigma_mg = -1"]),
        (
            "[imu.accel]\nbias_sigma_mg = -2\n",
            ["imu.accel.bias_sigma_mg = -2", "greater than or equal to 0"],
        ),
        (
            "[imu.gyro]\nbias_sigma_dph = -10\n",
            ["imu.gyro.bias_sigma_dph = -10", "greater than or equal to 0"],
        ),
        ("[imu.gyro]\nbias_sigma_dph = inf\n", ["imu.gyro.bias_sigma_dph = inf", "finite number"]),
        (
            "[imu.accel]\ngm_sigma_mg = 0\n",
            ["imu.accel", "gm_sigma_mg = 0 and bias_sigma_mg = 0", "one must be > 0"],
        ),
        (
            "[[imu.faults]]\nimu = 5\nsensor = 'accel'\naxis = 'z'\nkind = 'step'\nstart_s = 3\nmagnitude_mg = 12\n",
            ["faults[0].imu = 5 does not exist", "0..2"],
        ),
        # checked here once, so that no stage meets them (they raise ValueError for API misuse)
        ("[imu.accel]\ngm_sigma_mg = inf\n", ["imu.accel.gm_sigma_mg = inf", "finite number"]),
        ("[imu.gyro]\nnoise_density_dps_rthz = nan\n", ["imu.gyro.noise_density_dps_rthz"]),
        (
            "[imu]\nrate_hz = 105\n",
            ["imu.rate_hz = 105 / navigator.output_rate_hz = 10", "whole number"],
        ),
        (
            "[navigator]\noutput_rate_hz = 5\n[gbas]\nupdate_rate_hz = 2\n",
            ["navigator.output_rate_hz = 5 / gbas.update_rate_hz = 2", "whole number"],
        ),
        (
            "[fusion]\nfdi_test_interval_s = 0.015\nfdi_window_s = 0.99\nfdi_baseline_s = 9.99\n",
            ["fusion.fdi_test_interval_s = 0.015 × imu.rate_hz", "whole number"],
        ),
    ],
)
def test_bad_input_names_file_field_and_allowed(tmp_path, text, expected):
    with pytest.raises(InputError) as exc:
        load_scenario(_write(tmp_path, text))
    msg = str(exc.value)
    for part in expected:
        assert part in msg, msg


def test_missing_file_lists_shipped(tmp_path):
    with pytest.raises(InputError, match="no such scenario file.*edve-rwy26"):
        load_scenario(tmp_path / "nope.toml")


def test_shipped_name_resolves():
    assert load_scenario("edve-rwy26") == default_scenario()


def test_with_updates_validates():
    sc = Scenario().with_updates({"imu": {"count": 1}})
    assert sc.imu.count == 1
    with pytest.raises(InputError, match="gbas.mask_deg = 99"):
        Scenario().with_updates({"gbas": {"mask_deg": 99}})


def test_signing_key_file_is_found_next_to_the_scenario(tmp_path, monkeypatch):
    d = tmp_path / "mine"
    d.mkdir()
    (d / "mavlink.key").write_text("a passphrase\n")
    (d / "signed.toml").write_text('[telemetry]\nsigning_key_file = "mavlink.key"\n')
    monkeypatch.chdir(tmp_path)  # not the scenario's directory
    sc = load_scenario(d / "signed.toml")
    assert Path(sc.telemetry.signing_key_file) == (d / "mavlink.key").resolve()
