"""cosim.geo against WGS-84 values, round trips and pymap3d as an independent oracle."""

import numpy as np
import pymap3d
import pytest

from cosim import geo


@pytest.mark.parametrize("lat_deg", [0.0, 45.0, 90.0, -90.0, 52.32])
@pytest.mark.parametrize("h_m", [0.0, 10_000.0])
def test_lla_ecef_round_trip_1e9_m(lat_deg, h_m):
    lat, lon = np.radians(lat_deg), np.radians(10.57)
    r = geo.lla_to_ecef(lat, lon, h_m)
    lat2, lon2, h2 = geo.ecef_to_lla(r)
    # back to ECEF: the round trip closes to a few ulp of the coordinate (9.3e-10 m at 6.4e6 m):
    # the forward transform rounds its sines and products too (numpy 2.4: 3 ulp of a 3.9e6 m
    # x, 1.4e-9 m, at 52.32°, 10 km; the inverse itself is within 1e-9 m in h and latitude)
    assert np.abs(geo.lla_to_ecef(lat2, lon2, h2) - r).max() <= 4.0 * np.spacing(geo.A_M)
    assert abs(h2 - h_m) <= 1e-9
    assert abs(lat2 - lat) * geo.A_M <= 1e-9


def test_agrees_with_pymap3d_on_1000_random_points():
    rng = np.random.default_rng(7)
    lat = rng.uniform(-np.pi / 2, np.pi / 2, 1000)
    lon = rng.uniform(-np.pi, np.pi, 1000)
    h = rng.uniform(-100.0, 30_000.0, 1000)
    r = geo.lla_to_ecef(lat, lon, h)
    x, y, z = pymap3d.geodetic2ecef(lat, lon, h, deg=False)
    assert np.abs(r - np.stack([x, y, z], -1)).max() < 1e-6
    lat2, lon2, h2 = geo.ecef_to_lla(r)
    lat3, lon3, h3 = pymap3d.ecef2geodetic(*r.T, deg=False)
    assert np.abs(h2 - h3).max() < 1e-6 and np.abs(lat2 - lat3).max() < 1e-12
    lat0, lon0, h0 = np.radians(52.32), np.radians(10.57), 128.0
    n, e, d = pymap3d.geodetic2ned(lat, lon, h, lat0, lon0, h0, deg=False)
    r_n = geo.lla_to_ned(lat, lon, h, lat0, lon0, h0)
    assert np.abs(r_n - np.stack([n, e, d], -1)).max() < 1e-6
    back = np.stack(geo.ned_to_lla(r_n, lat0, lon0, h0), -1)
    assert np.abs(back[:, 2] - h).max() < 1e-6


def test_normal_gravity_matches_wgs84_equator_and_pole():
    assert abs(geo.normal_gravity(0.0, 0.0) - 9.7803253359) < 1e-6
    assert abs(geo.normal_gravity(np.pi / 2, 0.0) - 9.8321849378) < 1e-6
    # free-air gradient ≈ −3.086e-6 s⁻² near the surface
    grad = (geo.normal_gravity(0.9, 100.0) - geo.normal_gravity(0.9, 0.0)) / 100.0
    assert abs(grad + 3.086e-6) < 0.01e-6


def test_radii_and_rates():
    R_N, R_E = geo.radii_of_curvature(0.0)
    assert abs(R_E - geo.A_M) < 1e-9 and abs(R_N - geo.A_M * (1 - geo.E2)) < 1e-6
    w = geo.earth_rate_n(np.radians(52.0))
    assert np.isclose(np.linalg.norm(w), geo.OMEGA_IE_RADPS) and w[1] == 0.0
    # flying east at the equator: transport rate is v/(R+h) about north
    w_en = geo.transport_rate_n(0.0, 0.0, np.array([0.0, 100.0, 0.0]))
    assert np.allclose(w_en, [100.0 / geo.A_M, 0.0, 0.0])


def test_ecef_to_ned_matrix_is_a_rotation():
    C = geo.ecef_to_ned_matrix(np.radians([10.0, 52.3, 89.9]), np.radians([0.0, 10.5, -170.0]))
    assert np.allclose(C @ np.swapaxes(C, -1, -2), np.eye(3), atol=1e-15)
    assert np.allclose(np.linalg.det(C), 1.0)


@pytest.mark.parametrize("pitch_deg", [0.0, 45.0, 89.9, 89.9999, -89.9999])
def test_dcm_quat_euler_round_trips_near_gimbal_lock(pitch_deg):
    rng = np.random.default_rng(3)
    roll, yaw = rng.uniform(-np.pi, np.pi, (2, 50))
    pitch = np.full(50, np.radians(pitch_deg))
    C = geo.euler_to_dcm(roll, pitch, yaw)
    q = geo.euler_to_quat(roll, pitch, yaw)
    assert np.abs(geo.quat_to_dcm(q) - C).max() < 1e-14
    assert np.abs(geo.quat_to_dcm(geo.dcm_to_quat(C)) - C).max() < 1e-14
    # Euler angles themselves are ill-defined at gimbal lock: compare the rotations they give
    assert np.abs(geo.euler_to_dcm(*geo.dcm_to_euler(C)) - C).max() < 1e-9
    assert np.abs(geo.euler_to_dcm(*geo.quat_to_euler(q)) - C).max() < 1e-9
    if abs(pitch_deg) < 89:
        r2, p2, y2 = geo.dcm_to_euler(C)
        assert np.allclose(r2, roll) and np.allclose(p2, pitch) and np.allclose(y2, yaw)


def test_rotation_vector_and_quaternion_algebra():
    rng = np.random.default_rng(5)
    phi = rng.normal(size=(20, 3)) * np.array([[1.0], [1e-6]] * 10)
    q = geo.rotvec_to_quat(phi)
    assert np.allclose(np.linalg.norm(q, axis=-1), 1.0)
    assert np.abs(geo.quat_to_dcm(q) - geo.rotvec_to_dcm(phi)).max() < 1e-14
    # composing two rotations about the same axis adds the angles
    axis = np.array([0.0, 0.6, 0.8])
    q12 = geo.quat_multiply(geo.rotvec_to_quat(0.3 * axis), geo.rotvec_to_quat(0.5 * axis))
    assert np.allclose(q12, geo.rotvec_to_quat(0.8 * axis))
    assert np.allclose(geo.quat_multiply(q[0], geo.quat_conjugate(q[0])), [1, 0, 0, 0])
    # the DCM rotates a vector as q ⊗ v ⊗ q*
    v = np.array([0.3, -1.0, 2.0])
    qv = geo.quat_multiply(geo.quat_multiply(q[0], np.r_[0.0, v]), geo.quat_conjugate(q[0]))
    assert np.allclose(qv[1:], geo.quat_to_dcm(q[0]) @ v)


def test_skew_is_the_cross_product():
    a, b = np.array([1.0, 2.0, 3.0]), np.array([-0.5, 0.1, 4.0])
    assert np.allclose(geo.skew(a) @ b, np.cross(a, b))


def test_one_quaternion_gives_the_batch_rows_bit_for_bit():
    # a single run takes quat_to_dcm's Python-float path, a batch the array path: run i must get
    # the same DCM either way (batch invariance), and both must be the rotation of the quaternion
    rng = np.random.default_rng(4)
    q = rng.normal(size=(2000, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    C = geo.quat_to_dcm(q)
    for i in range(len(q)):
        assert np.array_equal(geo.quat_to_dcm(q[i : i + 1])[0], C[i])
        assert np.array_equal(geo.quat_to_dcm(q[i]), C[i])
    assert geo.quat_to_dcm(q[0]).shape == (3, 3) and geo.quat_to_dcm(q[:1]).shape == (1, 3, 3)
    # the batch kernel (cosim._geo_kernels) is _dcm_rows' numpy expressions on whole arrays, and
    # takes any layout: a strided 3-D batch gives its elements' DCMs
    rows = geo._dcm_rows(*(q[:, i] for i in range(4)))
    assert np.array_equal(C, np.stack([np.stack(row, axis=-1) for row in rows], axis=-2))
    strided = q.reshape(50, 40, 4)[:, ::3]
    assert np.array_equal(geo.quat_to_dcm(strided), C.reshape(50, 40, 3, 3)[:, ::3])
    np.testing.assert_allclose(
        C @ np.swapaxes(C, -1, -2), np.broadcast_to(np.eye(3), C.shape), atol=1e-15
    )
    # the rotation of v by q is q ⊗ [0, v] ⊗ q*
    v = rng.normal(size=(2000, 3))
    pure = np.concatenate([np.zeros((2000, 1)), v], axis=1)
    turned = geo.quat_multiply(geo.quat_multiply(q, pure), geo.quat_conjugate(q))[:, 1:]
    np.testing.assert_allclose((C @ v[..., None])[..., 0], turned, atol=1e-14)


def test_a_small_ned_offset_to_lla_agrees_with_the_exact_transform():
    # first order in |d|/R: the neglected terms are below |d|² (1 + |tan lat|) / R
    rng = np.random.default_rng(5)
    n = 500
    lat = np.radians(rng.uniform(-80, 80, n))
    lon, h = np.radians(rng.uniform(-180, 180, n)), rng.uniform(-100, 9000, n)
    for size_m in (1.0, 10.0, 100.0):
        d = rng.normal(size=(n, 3))
        d *= size_m / np.linalg.norm(d, axis=1, keepdims=True)
        approx = geo.lla_to_ecef(*geo.ned_offset_to_lla(d, lat, lon, h))
        gap = np.linalg.norm(approx - geo.ned_to_ecef(d, lat, lon, h), axis=1)
        bound = size_m**2 * (1 + np.abs(np.tan(lat))) / geo.radii_of_curvature(lat)[0]
        assert np.all(gap < bound), size_m
        assert gap.max() > bound.max() / 100  # and it is the first-order formula, not the exact
