"""Bad input and leaving the flight envelope: clear errors, exit status 2."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.errors import InputError
from cosim.flight import Flight, FlightEnvelopeError
from cosim.flight.flight import check_envelope
from cosim.installation import shipped_aircraft
from cosim.scenario import load_scenario


def _fly_out(flight):
    while not flight.done:
        flight.advance(100)


def test_unknown_model_lists_the_aircraft_cosim_flies(scenario):
    # The aircraft of aircraft/, not the ~60 models of the jsbsim wheel, most
    # of which do not fly an approach (A320, c172p and ball do not trim).
    with pytest.raises(InputError) as err:
        scenario.with_updates({"aircraft": {"model": "B737-MAX"}})
    msg = str(err.value)
    assert "aircraft.model = 'B737-MAX'" in msg and "\n" not in msg
    assert "shipped: 737, DHC6, c310" in msg and "A320" not in msg and "ball" not in msg
    assert err.value.exit_status == 2
    assert shipped_aircraft() == ["737", "DHC6", "c310"]


def test_unknown_model_in_a_scenario_file_names_the_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[aircraft]\nmodel = "Cessna-310"\n', encoding="utf-8")
    with pytest.raises(InputError) as err:
        load_scenario(bad)
    msg = str(err.value)
    assert str(bad) in msg and "aircraft.model = 'Cessna-310'" in msg and "c310" in msg


def test_a_gust_needs_a_duration(scenario):
    with pytest.raises(InputError, match="gust_duration_s"):
        scenario.with_updates({"environment": {"gust_speed_kt": 10.0}})


def test_trim_failure_says_which_initial_condition_to_change(scenario):
    # A 737 with full flaps cannot hold a 3° path at 60 KCAS (it trims from ~130 KCAS).
    slow = {"installation": {"approach": {"speed_kcas": 60.0}}}
    with pytest.raises(InputError) as err:
        Flight(scenario.with_updates({"aircraft": slow}))
    msg = str(err.value)
    assert "trim failed" in msg and "aircraft 737 at 60 KCAS, flaps 1, gear down" in msg
    assert "approach.speed_kcas" in msg and "\n" not in msg
    assert not isinstance(err.value, FlightEnvelopeError)


def test_stall_names_time_and_state(scenario):
    # Moderate turbulence moves alpha by several degrees from its 3.9° trim: with the envelope
    # limit set at 5.5° the flight must stop at the first exceedance, within the first seconds.
    sc = scenario.with_updates(
        {
            "aircraft": {"installation": {"approach": {"stall_alpha_deg": 5.5}}},
            "environment": {"turbulence": "moderate"},
        }
    )
    with pytest.raises(FlightEnvelopeError) as err:
        _fly_out(Flight(sc))
    msg = str(err.value)
    assert "stall" in msg and "stall_alpha_deg = 5.5" in msg and "aircraft 737 at 140 KCAS" in msg
    assert "at t = " in msg and "KCAS" in msg and "alpha" in msg
    assert err.value.exit_status == 2


def test_ground_contact_before_the_threshold(scenario):
    # A position source 300 m too high: the guidance follows the false glide path into the
    # ground 2.7 km before the threshold, about 45 s after a start 6 km out.
    def too_high(t_s, lat, lon, h):
        return lat, lon, h + 300.0

    sc = scenario.with_updates({"aircraft": {"start_distance_m": 6000.0}})
    with pytest.raises(FlightEnvelopeError) as err:
        _fly_out(Flight(sc, too_high))
    msg = str(err.value)
    assert "ground contact" in msg and "before the threshold" in msg and "at t = " in msg
    t = float(msg.split("at t = ")[1].split(" s")[0])
    assert 20.0 < t < 80.0


_STATE = (0.9131, 0.1846, 500.0, -6.0, -72.0, 3.8, 0.0, 0.015, 4.62, 140.0, 0.068, 0.5, 0.0)


@pytest.mark.parametrize(
    "index, value, words",
    [
        (2, math.nan, "non-finite"),
        (4, math.inf, "non-finite"),
        (10, math.radians(16.0), "stall"),
        (6, math.radians(70.0), "loss of control"),
        (7, math.radians(-35.0), "loss of control"),
    ],
)
def test_envelope_checks(index, value, words):
    s = list(_STATE)
    s[index] = value
    with pytest.raises(FlightEnvelopeError, match=words) as err:
        check_envelope(1.0, tuple(s), math.radians(15.0))
    assert "at t = 1.00 s" in str(err.value)
    check_envelope(1.0, _STATE, math.radians(15.0))  # nominal: no error


def test_stall_alpha_is_not_checked_on_the_ground():
    s = list(_STATE)
    s[10], s[12] = math.radians(16.0), 1.0
    check_envelope(1.0, tuple(s), math.radians(15.0))
    assert np.isfinite(s[10])
