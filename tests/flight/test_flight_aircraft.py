"""Aircraft as data: a user's own directory flies, JSBSim's own output
stays off stdout, and an aircraft that cannot fly the approach says so in one line (exit 2)."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys

import numpy as np
import pytest

from cosim import approach
from cosim.errors import InputError
from cosim.flight import Flight, FlightEnvelopeError, concat_blocks
from cosim.flight.fdm import jsbsim_root
from cosim.installation import INSTALLATION_FILE, aircraft_dir
from cosim.scenario import load_scenario

_SHORT = '[scenario]\nduration_s = {d}\n[gbas]\noutages = []\n[aircraft]\nmodel = "{m}"\n'


def _own_c310(tmp_path, name="mytwin"):
    """A user's aircraft directory in JSBSim's layout: the c310's XML as its own model."""
    d = tmp_path / name
    d.mkdir()
    src = jsbsim_root() / "aircraft" / "c310"
    shutil.copy(src / "c310.xml", d / f"{name}.xml")
    shutil.copy(src / "c310ap.xml", d / "c310ap.xml")  # the autopilot file the XML includes
    text = (aircraft_dir("c310") / INSTALLATION_FILE).read_text(encoding="utf-8")
    text = text.replace('model = "c310"', f'model = "{name}"').replace(
        'source = "wheel"', 'source = "directory"'
    )
    (d / INSTALLATION_FILE).write_text(text, encoding="utf-8")
    return d


def _scenario(tmp_path, model, duration_s=20.0, extra=""):
    p = tmp_path / "s.toml"
    p.write_text(_SHORT.format(d=duration_s, m=model) + extra, encoding="utf-8")
    return p


def _fly(sc, n):
    f = Flight(sc)
    return concat_blocks([f.advance(100) for _ in range(n // 100)])


def test_a_user_directory_with_its_own_jsbsim_model_flies(tmp_path):
    # The same XML as the wheel's c310, loaded from the user's directory (model = "path",
    # relative to the scenario file): the same flight, bit for bit.
    _own_c310(tmp_path)
    own = load_scenario(_scenario(tmp_path, "./mytwin", extra="start_distance_m = 15500.0\n"))
    assert own.aircraft.resolved.jsbsim.source == "directory"
    wheel = own.with_updates({"aircraft": {"model": "c310"}})
    a, b = _fly(own, 1000), _fly(wheel, 1000)
    np.testing.assert_array_equal(a.dv_b_mps, b.dv_b_mps)
    np.testing.assert_array_equal(a.h_m, b.h_m)
    assert abs(a.vert_dev_m).max() < 1.0 and abs(a.airspeed_kcas - 100.0).max() < 1.0


def _cosim(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "cosim", *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=cwd,
    )


def test_cosim_run_on_a_user_aircraft_keeps_stdout_for_json(tmp_path):
    _own_c310(tmp_path)
    sc = _scenario(tmp_path, "./mytwin", duration_s=3.0, extra="start_distance_m = 15500.0\n")
    out = _cosim("run", str(sc), "--json", "--out", str(tmp_path / "run"))
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)  # nothing but the JSON object on stdout
    assert summary["runs"] == 1


def test_jsbsim_complaints_stay_off_stdout_and_end_in_one_line(tmp_path):
    # JSBSim's "ball" (a model that cannot fly an approach) prints warnings on C stdout while it
    # loads; as a user's aircraft it fails to trim: one line on stderr, nothing on stdout.
    d = tmp_path / "ball"
    d.mkdir()
    shutil.copy(jsbsim_root() / "aircraft" / "ball" / "ball.xml", d / "ball.xml")
    text = (aircraft_dir("c310") / INSTALLATION_FILE).read_text(encoding="utf-8")
    text = text.replace('model = "c310"', 'model = "ball"').replace(
        'source = "wheel"', 'source = "directory"'
    )
    (d / INSTALLATION_FILE).write_text(text, encoding="utf-8")
    out = _cosim("run", str(_scenario(tmp_path, "./ball", 3.0)), "--json", "--out", "r")
    assert out.returncode == 2 and out.stdout == ""
    assert "Traceback" not in out.stderr and len(out.stderr.strip().splitlines()) == 1
    assert "trim failed" in out.stderr and "aircraft ball at 100 KCAS, flaps 1" in out.stderr


def test_a_model_jsbsim_cannot_load_is_one_clear_line(tmp_path):
    d = _own_c310(tmp_path)
    (d / "c310ap.xml").unlink()  # the XML includes a file that is not there
    with pytest.raises(InputError) as err:
        Flight(load_scenario(_scenario(tmp_path, "./mytwin")))
    msg = str(err.value)
    assert "JSBSim could not load" in msg and "mytwin.xml" in msg and "c310ap" in msg
    assert "\n" not in msg and err.value.exit_status == 2


def test_a_configuration_that_does_not_trim_is_one_clear_line(tmp_path):
    # The DHC-6 model does not trim at 80 KCAS with full flaps (40°): which aircraft, which
    # speed and configuration, what failed; exit status 2, no traceback.
    sc = _scenario(
        tmp_path, "DHC6", 3.0, extra="[aircraft.installation.approach]\nflaps_norm = 1.0\n"
    )
    out = _cosim("run", str(sc), "--json", "--out", str(tmp_path / "run"))
    assert out.returncode == 2 and out.stdout == "" and "Traceback" not in out.stderr
    assert (
        "trim failed" in out.stderr and "aircraft DHC6 at 80 KCAS, flaps 1, gear down" in out.stderr
    )
    assert not (tmp_path / "run").exists()


def test_losing_the_glide_path_is_one_clear_line(scenario):
    # Once established, a deviation the guidance flies on beyond full scale (2 dots) above the
    # decision height means the aircraft cannot hold the path: here a position source that
    # jumps 150 m (5 dots, 4 km out) high at 5 s.
    fas = approach.Fas.from_config(scenario.approach)

    def jumps(t_s, lat, lon, h):
        return lat, lon, h + (150.0 if t_s >= 5.0 else 0.0)

    sc = scenario.with_updates(
        {
            "aircraft": {"start_distance_m": 4000.0},
            "scenario": {"duration_s": 30.0},
            "gbas": {"outages": []},
        }
    )
    f = Flight(sc, jumps)
    with pytest.raises(FlightEnvelopeError) as err:
        while not f.done:
            f.advance(100)
    msg = str(err.value)
    assert "cannot hold the glide path, vertical deviation +150.0 m" in msg
    assert "aircraft 737 at 140 KCAS, flaps 1, gear down" in msg and "at t = 5.0" in msg
    dot = (4000.0 + fas.gpip_beyond_ltp_m) * math.tan(math.radians(0.35))
    assert 150.0 / dot > 2.0
