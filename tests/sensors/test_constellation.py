"""GPS constellation: almanac reading, Keplerian positions, elevation/azimuth, masks, bad files."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq

from cosim import geo, timebase
from cosim.errors import InputError
from cosim.sensors import constellation as cst

DATA = Path(__file__).resolve().parent.parent / "data"
REAL_YUMA = DATA / "almanac-gps-2020-01-01.yuma.txt"
MOPS_YUMA = DATA / "almanac-mops-24sat.yuma.txt"
EDVE = (np.deg2rad(52.320297), np.deg2rad(10.575681), 127.8)
GPS_ORBIT_RADIUS_M = 26_560e3
MU_GPS = 3.986005e14  # IS-GPS-200
OMEGA_E_GPS = 7.2921151467e-5


def _day_gps_s(epoch: datetime, step_s: float = 60.0) -> np.ndarray:
    return timebase.gps_seconds(epoch, np.arange(0.0, 86400.0, step_s))


def test_yuma_reader_reads_every_block():
    real, mops = cst.load_yuma(REAL_YUMA), cst.load_yuma(MOPS_YUMA)
    assert real.n_sats == 31 and mops.n_sats == 24
    assert real.prn[0] == 1 and real.week[0] == 38 and real.toa_s[0] == 503808.0
    assert real.sqrt_a_m05[0] == pytest.approx(5153.594238, abs=1e-9)
    assert real.omega0_rad[0] == pytest.approx(-0.5806106047, abs=1e-12)
    # the shipped MOPS file (importlib.resources) is the DO-229 almanac of tests/data
    shipped = cst.mops_24()
    np.testing.assert_array_equal(shipped.m0_rad, mops.m0_rad)
    assert shipped.source == "mops-24"


@pytest.mark.parametrize(
    "alm",
    [cst.sps_nominal_24(), cst.mops_24()],
    ids=["sps-nominal", "mops-yuma"],
)
def test_nominal_orbit_radius_is_26560_km(alm):
    r = cst.satellite_positions_ecef(alm, _day_gps_s(datetime(2009, 11, 27, tzinfo=UTC)))
    assert r.shape == (1440, 24, 3)
    radius = np.linalg.norm(r, axis=-1)
    # circular orbits: the radius is the semi-major axis at every instant, ±0.1 % of 26,560 km
    np.testing.assert_allclose(radius, GPS_ORBIT_RADIUS_M, rtol=1e-3)


def test_real_yuma_orbit_radius_is_26560_km():
    alm = cst.load_yuma(REAL_YUMA)
    t = timebase.gps_seconds(datetime(2020, 1, 1, tzinfo=UTC), np.arange(0.0, 43200.0, 30.0))
    radius = np.linalg.norm(cst.satellite_positions_ecef(alm, t), axis=-1)
    # over one orbit (12 h) the mean of perigee and apogee radius is the semi-major axis
    a_m = 0.5 * (radius.max(axis=0) + radius.min(axis=0))
    np.testing.assert_allclose(a_m, GPS_ORBIT_RADIUS_M, rtol=1e-3)
    a_file = alm.sqrt_a_m05**2  # and the radius stays inside a(1 ± e) (2 m slack: 30 s sampling)
    assert np.all(radius <= a_file * (1 + alm.e) + 2.0)
    assert np.all(radius >= a_file * (1 - alm.e) - 2.0)


def _kepler_direct(alm: cst.Almanac, j: int, tk_s: float) -> np.ndarray:
    """IS-GPS-200 Table 20-IV written out for one satellite (Kepler root by bracketing)."""
    a = alm.sqrt_a_m05[j] ** 2
    e, w, i = alm.e[j], alm.w_rad[j], alm.i0_rad[j]
    m = alm.m0_rad[j] + np.sqrt(MU_GPS / a**3) * tk_s
    E = brentq(lambda x: x - e * np.sin(x) - m, m - 1.0, m + 1.0, xtol=1e-15)
    nu = 2.0 * np.arctan(np.sqrt((1 + e) / (1 - e)) * np.tan(E / 2.0))
    r = a * (1 - e * np.cos(E))
    node = alm.omega0_rad[j] + (alm.omega_dot_radps[j] - OMEGA_E_GPS) * tk_s
    node -= OMEGA_E_GPS * alm.toa_s[j]

    def rot3(x):
        return np.array([[np.cos(x), -np.sin(x), 0], [np.sin(x), np.cos(x), 0], [0, 0, 1]])

    def rot1(x):
        return np.array([[1, 0, 0], [0, np.cos(x), -np.sin(x)], [0, np.sin(x), np.cos(x)]])

    return rot3(node) @ rot1(i) @ rot3(w) @ np.array([r * np.cos(nu), r * np.sin(nu), 0.0])


@pytest.mark.parametrize("tk_s", [0.0, 7200.0])
def test_yuma_position_matches_direct_kepler(tk_s):
    alm = cst.load_yuma(REAL_YUMA)
    # week 38 of the file is GPS week 2086 after the 2019 rollover (1 January 2020)
    t_oa = (alm.week[0] + 2048) * timebase.SECONDS_PER_WEEK + alm.toa_s[0]
    r = cst.satellite_positions_ecef(alm, np.array([t_oa + tk_s]))[0]
    for j in (0, 5, 17):
        # 1 mm: both evaluate the same closed form in double precision at 2.6e7 m
        np.testing.assert_allclose(r[j], _kepler_direct(alm, j, tk_s), atol=1e-3, rtol=0)
    # a 10-bit week resolves to the toa nearest in time: one rollover earlier gives the same tk
    r_1999 = cst.satellite_positions_ecef(alm, np.array([t_oa - 1024 * 604800.0 + tk_s]))[0]
    np.testing.assert_allclose(r_1999, r, atol=1e-6)


def test_sps_table_matches_circular_orbit_formula():
    """The circular-orbit positions of the SPS PS (2001): X = a(cos u cos λ − sin u cos i sin λ), …, λ = RAAN − θ_G(t)."""
    alm = cst.sps_nominal_24()
    epoch = datetime(1993, 7, 1, tzinfo=UTC)
    dt = np.array([0.0, 6 * 3600.0])
    r = cst.satellite_positions_ecef(alm, timebase.gps_seconds(epoch, dt))
    a, inc = 26_559_700.0, np.deg2rad(55.0)
    n = np.sqrt(MU_GPS / a**3)
    for j, (raan_deg, u0_deg) in {0: (272.847, 268.126), 13: (92.847, 265.446)}.items():
        for k in range(dt.size):
            u = np.deg2rad(u0_deg) + n * dt[k]
            lam = np.deg2rad(raan_deg - 279.06) - OMEGA_E_GPS * dt[k]
            want = a * np.array(
                [
                    np.cos(u) * np.cos(lam) - np.sin(u) * np.cos(inc) * np.sin(lam),
                    np.cos(u) * np.sin(lam) + np.sin(u) * np.cos(inc) * np.cos(lam),
                    np.sin(u) * np.sin(inc),
                ]
            )
            np.testing.assert_allclose(r[k, j], want, atol=1e-3)


def test_elevation_azimuth_of_placed_satellites():
    lat, lon, h = EDVE
    # satellites placed by NED offsets: overhead, north at 45°, east at 30°, south-west at 10°
    offsets = []
    for el_deg, az_deg in [(90.0, 0.0), (45.0, 0.0), (30.0, 90.0), (10.0, 225.0)]:
        el, az = np.deg2rad(el_deg), np.deg2rad(az_deg)
        offsets.append(
            2e7 * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])
        )
    r_sat = geo.ned_to_ecef(np.array(offsets), lat, lon, h)[None]
    el, az = cst.elevation_azimuth(r_sat, [lat], [lon], [h])
    np.testing.assert_allclose(np.rad2deg(el[0]), [90.0, 45.0, 30.0, 10.0], atol=1e-9)
    d_az = np.angle(np.exp(1j * (az[0, 1:] - np.deg2rad([0.0, 90.0, 225.0]))))
    np.testing.assert_allclose(np.rad2deg(d_az), 0.0, atol=1e-9)
    assert np.all((az >= 0) & (az < 2 * np.pi))


def test_visible_mask_and_its_range():
    el = np.deg2rad([-3.0, 4.9, 5.0, 60.0])
    np.testing.assert_array_equal(cst.visible(el, np.deg2rad(5.0)), [False, False, True, True])
    for bad_deg in (-1.0, 30.5, 45.0):
        with pytest.raises(InputError, match="0-30 deg"):
            cst.visible(el, np.deg2rad(bad_deg))


def test_constellation_by_name_and_path():
    assert cst.constellation("mops-24").n_sats == 24
    assert cst.constellation("sps-24").source == "sps-24"
    assert cst.constellation(REAL_YUMA.name, base_dir=DATA).n_sats == 31


# --- bad almanac files: InputError naming the file and the line --------------------------------


def _write(tmp_path: Path, lines: list[str]) -> Path:
    p = tmp_path / "bad.yuma.txt"
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return p


def test_missing_almanac_file(tmp_path):
    p = tmp_path / "nope.txt"
    with pytest.raises(InputError, match=str(p)):
        cst.load_yuma(p)


def test_truncated_almanac_names_file_and_line(tmp_path):
    lines = MOPS_YUMA.read_text().splitlines()
    cut = lines[: 15 + 8]  # block 1 whole (lines 1-14 and a blank), block 2 up to its 7th field
    p = _write(tmp_path, cut)
    with pytest.raises(InputError, match=rf"{p}:16: almanac block truncated, missing .*omega0"):
        cst.load_yuma(p)


def test_non_numeric_field_names_file_and_line(tmp_path):
    lines = MOPS_YUMA.read_text().splitlines()
    lines[20] = "Orbital Inclination(rad):   0.95993X"
    p = _write(tmp_path, lines)
    with pytest.raises(InputError, match=rf"{p}:21: field 'i0_rad' is not a number"):
        cst.load_yuma(p)


def test_unknown_line_and_empty_file(tmp_path):
    lines = MOPS_YUMA.read_text().splitlines()
    lines[3] = "Something else: 1.0"
    p = _write(tmp_path, lines)
    with pytest.raises(InputError, match=rf"{p}:4: not a YUMA almanac line"):
        cst.load_yuma(p)
    with pytest.raises(InputError, match="no almanac block"):
        cst.load_yuma(_write(tmp_path, [""]))


def test_kepler_steps_only_where_e_moved_are_the_eight_full_steps_bit_for_bit():
    # _solve_kepler takes each Newton step only where the previous one moved E: an element the
    # step left unchanged is at the iteration's fixed point, so the result is the full 8 steps'
    rng = np.random.default_rng(12)
    for e_max in (0.0, 0.03, 0.3):
        m = rng.uniform(-20.0, 20.0, (601, 31))
        e = rng.uniform(0.0, e_max, 31)
        E = m + e * np.sin(m)
        for _ in range(8):
            E = E - (E - e * np.sin(E) - m) / (1.0 - e * np.cos(E))
        assert np.array_equal(cst._solve_kepler(m, e), E)
