"""aircraft/<name>/installation.toml: the schema, the shipped aircraft, scenario
overrides, the structural frame, and one clear line for every bad value."""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from cosim.errors import InputError
from cosim.installation import (
    CO_LOCATED,
    INSTALLATION_FILE,
    aircraft_dir,
    aircraft_root,
    imu_mounts,
    load_installation,
    shipped_aircraft,
    structural_to_body_m,
)
from cosim.scenario import default_scenario, load_scenario, scenario_to_toml, validate_scenario


def test_the_shipped_aircraft_and_their_files():
    assert shipped_aircraft() == ["737", "DHC6", "c310"]  # the default first
    for name in shipped_aircraft():
        d = aircraft_dir(name)
        assert d.parent == aircraft_root() and (d / INSTALLATION_FILE).is_file()
        inst = load_installation(d)
        assert inst.jsbsim.source == "wheel" and inst.description
    # the package reaches the top-level aircraft/ through cosim/aircraft (a relative symlink)
    assert (aircraft_root() / "737" / INSTALLATION_FILE).resolve() == (
        aircraft_root().resolve() / "737" / INSTALLATION_FILE
    )


def test_the_approach_configurations():
    # docs/truth.md: the 737 trims at 140 KCAS flaps full, the DHC-6 at 80 KCAS; the c310 at
    # 100 KCAS (cosim's frozen-state trim).
    got = {n: load_installation(aircraft_dir(n)).approach for n in shipped_aircraft()}
    assert (got["737"].speed_kcas, got["737"].flaps_norm) == (140.0, 1.0)
    assert (got["DHC6"].speed_kcas, got["DHC6"].flaps_norm) == (80.0, 0.25)
    assert (got["c310"].speed_kcas, got["c310"].flaps_norm) == (100.0, 1.0)


def _separations_m(points):
    p = np.asarray(points)
    return [np.linalg.norm(p[i] - p[j]) for i in range(len(p)) for j in range(i)]


def test_realistic_installations_sit_where_real_ones_sit():
    # 737: the E/E bay aft of the nose gear (x = 158 in in the model), 8-10 m ahead of the CG
    # (x = 611 in on the approach), three IMUs 1-2 m apart; the antenna on the crown, above the
    # CG. DHC-6: a cabin rack within 1.5 m of the CG (x = 209 in), 0.5-2 m apart. (The CGs are
    # JSBSim's at the start of the approach, tests/flight.)
    cg = {"737": np.array([610.8, 0.0, -35.1]), "DHC6": np.array([209.1, -0.4, -11.7])}
    sets = {"737": "e-e-bay", "DHC6": "cabin-rack"}
    for name, set_name in sets.items():
        inst = load_installation(aircraft_dir(name))
        imus = [m.structural_m for m in inst.imu_sets[set_name].imus]
        r = structural_to_body_m(np.array(imus), cg[name] * 0.0254)
        assert len(imus) == 3 and all(0.5 <= d <= 2.0 for d in _separations_m(imus))
        if name == "737":
            assert np.all((r[:, 0] > 8.0) & (r[:, 0] < 10.0))  # forward of the CG
            assert np.all(np.array(imus)[:, 0] > 158.0 * 0.0254)  # aft of the nose gear
        else:
            assert np.all(np.linalg.norm(r, axis=1) < 1.5)
        ant = structural_to_body_m(inst.gnss_antenna.structural_m, cg[name] * 0.0254)
        assert ant[2] < -1.0 and abs(ant[1]) < 0.02  # above the CG, on the centreline
    assert load_installation(aircraft_dir("c310")).imu_sets == {}  # co-located only


def test_structural_frame_to_body_axes():
    # JSBSim's structural frame: x aft, y right, z up; body: x forward, y right, z down.
    cg = np.array([10.0, 0.0, 1.0])
    np.testing.assert_array_equal(structural_to_body_m([8.0, 0.5, 2.0], cg), [2.0, 0.5, -1.0])
    # inches and metres give the same point
    a = load_installation(aircraft_dir("737")).gnss_antenna
    np.testing.assert_allclose(a.structural_m, np.array(a.location_in) * 0.0254)


def test_scenarios_choose_the_aircraft_and_override_any_installation_value():
    sc = default_scenario()
    assert sc.aircraft.model == "737" and sc.aircraft.imu_set == CO_LOCATED
    assert sc.aircraft.resolved.approach.speed_kcas == 140.0
    dhc6 = sc.with_updates({"aircraft": {"model": "DHC6"}})  # the DHC-6's own values
    assert dhc6.aircraft.resolved.approach.speed_kcas == 80.0
    assert dhc6.aircraft.resolved.set_names() == [CO_LOCATED, "cabin-rack"]
    over = {
        "approach": {"speed_kcas": 150.0},
        "guidance": {"k_h_ps": 0.2},
        "gnss_antenna": {"location_m": [10.0, 0.0, 2.0]},  # a location replaces the table
    }
    o = sc.with_updates({"aircraft": {"installation": over}}).aircraft.resolved
    assert o.approach.speed_kcas == 150.0 and o.approach.flaps_norm == 1.0  # the rest kept
    assert o.guidance.k_h_ps == 0.2 and o.guidance.k_theta == 8.0
    np.testing.assert_array_equal(o.gnss_antenna.structural_m, [10.0, 0.0, 2.0])
    # the resolved scenario loads back equal and names the installation it used
    text = scenario_to_toml(sc.with_updates({"aircraft": {"installation": over}}))
    assert "installation.toml (resolved sha256 " in text
    back = validate_scenario(tomllib.loads(text))
    assert back.aircraft.resolved == o


def test_imu_sets_give_the_first_k_imus():
    inst = load_installation(aircraft_dir("737"))
    assert imu_mounts(inst, CO_LOCATED, 3) is None
    assert len(imu_mounts(inst, "e-e-bay", 2)) == 2
    with pytest.raises(InputError, match="holds 3 IMU"):
        imu_mounts(inst, "e-e-bay", 4)
    sc = default_scenario()
    with pytest.raises(InputError) as err:
        sc.with_updates({"aircraft": {"imu_set": "e-e-bay"}, "imu": {"count": 4}})
    assert "imu.count = 4" in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(InputError, match="allowed: co-located, e-e-bay"):
        sc.with_updates({"aircraft": {"imu_set": "rack"}})


def test_the_old_aircraft_keys_say_where_they_went(tmp_path):
    old = tmp_path / "old.toml"
    old.write_text('[aircraft]\nmodel = "737"\napproach_speed_kcas = 150.0\n', encoding="utf-8")
    with pytest.raises(InputError) as err:
        load_scenario(old)
    msg = str(err.value)
    assert str(old) in msg and "[aircraft.installation.approach] speed_kcas" in msg


def _user_aircraft(tmp_path, text):
    d = tmp_path / "myplane"
    d.mkdir()
    (d / INSTALLATION_FILE).write_text(text, encoding="utf-8")
    sc = tmp_path / "s.toml"
    sc.write_text('[aircraft]\nmodel = "myplane/"\n', encoding="utf-8")
    return d, sc


_C310 = (aircraft_dir("c310") / INSTALLATION_FILE).read_text(encoding="utf-8")


@pytest.mark.parametrize(
    "old, new, words",
    [
        ("speed_kcas = 100.0", "speed_kcas = 500.0", "approach.speed_kcas = 500.0"),
        ("flaps_norm = 1.0", "flaps_norm = 1.5", "approach.flaps_norm = 1.5"),
        ("location_in = [10.0, 0.0, 50.0]", "location_in = [10.0, 0.0]", "location_in"),
        ("location_in = [10.0, 0.0, 50.0]", "", "exactly one of location_in, location_m"),
        ("location_in = [10.0, 0.0, 50.0]", "location_in = [10.0, nan, 50.0]", "finite"),
        ('source = "wheel"', 'source = "github"', "jsbsim.source = 'github'"),
        ("k_theta = 8.0", "k_theta = -8.0", "guidance.k_theta = -8.0"),
        ("k_theta = 8.0", "k_thetaa = 8.0", "unknown key 'guidance.k_thetaa'"),
        ('source = "wheel"', 'source = "directory"', "c310.xml does not exist"),
        ("[jsbsim]", "[jsbsim", "TOML syntax error"),
    ],
)
def test_a_bad_installation_value_is_one_clear_line(tmp_path, old, new, words):
    assert old in _C310
    d, sc = _user_aircraft(tmp_path, _C310.replace(old, new, 1))
    with pytest.raises(InputError) as err:
        load_scenario(sc)
    msg = str(err.value)
    assert words in msg and "\n" not in msg, msg
    assert str(d / INSTALLATION_FILE) in msg or "jsbsim" in msg, msg
    assert err.value.exit_status == 2


def test_cosim_run_with_a_bad_installation_value_exits_2_in_one_line(tmp_path):
    _, sc = _user_aircraft(tmp_path, _C310.replace("flaps_norm = 1.0", "flaps_norm = 1.5", 1))
    out = subprocess.run(
        [sys.executable, "-m", "cosim", "run", str(sc), "--out", str(tmp_path / "run")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and "approach.flaps_norm = 1.5" in out.stderr
    assert not (tmp_path / "run").exists()


def test_a_bad_imu_set_is_one_clear_line(tmp_path):
    text = _C310 + (
        "\n[imu_sets.rack]\n[[imu_sets.rack.imus]]\nlocation_in = [1.0, 2.0, 3.0]\n"
        "orientation_deg = [0.0, 400.0, 0.0]\n"
    )
    _, sc = _user_aircraft(tmp_path, text)
    with pytest.raises(InputError, match=r"imu_sets\.rack\.imus\[0\]\.orientation_deg"):
        load_scenario(sc)
    (tmp_path / "b").mkdir()
    _, sc = _user_aircraft(
        tmp_path / "b", _C310 + "\n[[imu_sets.co-located.imus]]\nlocation_in = [0.0, 0.0, 0.0]\n"
    )
    with pytest.raises(InputError, match="is built in"):
        load_scenario(sc)


def test_unknown_aircraft_and_missing_directories(tmp_path):
    sc = default_scenario()
    with pytest.raises(InputError, match="shipped: 737, DHC6, c310"):
        sc.with_updates({"aircraft": {"model": "A320"}})
    with pytest.raises(InputError, match="no such directory"):
        sc.with_updates({"aircraft": {"model": str(tmp_path / "none")}})
    with pytest.raises(InputError, match=f"has no {INSTALLATION_FILE}"):
        sc.with_updates({"aircraft": {"model": str(tmp_path)}})


def test_a_user_directory_is_found_next_to_its_scenario(tmp_path, monkeypatch):
    d, sc = _user_aircraft(tmp_path, _C310)
    monkeypatch.chdir(tmp_path.parent)  # not where the scenario is
    s = load_scenario(sc)
    assert s.aircraft.directory == d.resolve() and s.aircraft.resolved.approach.speed_kcas == 100.0
    # a copy of a shipped aircraft is an aircraft of its own
    shutil.copytree(aircraft_dir("DHC6"), tmp_path / "otter")
    s = s.with_updates({"aircraft": {"model": str(tmp_path / "otter")}})
    assert s.aircraft.resolved.approach.speed_kcas == 80.0
    assert math.isclose(s.aircraft.resolved.gnss_antenna.structural_m[2], 45.0 * 0.0254)
