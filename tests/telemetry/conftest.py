"""A synthetic 12 s approach as `TelemetryEpoch` s at 10 Hz, shared by the telemetry tests.

Straight descent on course 263° at 65 m/s along a 3° path, gentle roll oscillation; GBAS fixes at
2 Hz with 1 m noise, an outage over 3.0 s <= t < 6.0 s during which the coasting VPL grows past
VAL = 10 m (alert from 4.6 s); an IMU fault detected at 8.0 s, IMU 2 excluded from 8.5 s.
"""

from __future__ import annotations

import math
import socket
import sys
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

from cosim import geo
from cosim.telemetry.mavlink import TelemetryEpoch

EPOCH_UTC = datetime(2009, 11, 27, 10, 0, 0, tzinfo=UTC)
DT_S = 0.1
N_EPOCHS = 121  # 0.0 ... 12.0 s
K_IMU = 3
OUTAGE_S = (3.0, 6.0)
GEOID_M = 40.0
LTP_H_M = 127.8
RECEIVER = Path(__file__).with_name("mav_receiver.py")


def _epoch(t_s: float, rng: np.random.Generator) -> TelemetryEpoch:
    lat0, lon0, h0 = math.radians(52.3195), math.radians(10.5720), 500.0
    course, gs, gpa = math.radians(263.0), 65.0, math.radians(3.0)
    v_n = np.array([gs * math.cos(course), gs * math.sin(course), gs * math.tan(gpa)])
    r_n, r_e = (float(r) for r in geo.radii_of_curvature(lat0))
    lat = lat0 + v_n[0] * t_s / (r_n + h0)
    lon = lon0 + v_n[1] * t_s / ((r_e + h0) * math.cos(lat0))
    h = h0 - v_n[2] * t_s
    roll, pitch, yaw = 0.05 * math.sin(0.5 * t_s), 0.02, course + 0.01 * math.sin(t_s)
    available = not OUTAGE_S[0] <= t_s + 1e-9 < OUTAGE_S[1]
    coast_s = max(0.0, t_s - OUTAGE_S[0]) if not available else 0.0
    fresh = available and abs(t_s * 2.0 - round(t_s * 2.0)) < 1e-6
    noise = rng.normal(0.0, 1.0, 3)
    vpl = 5.0 + 2.0 * coast_s**2
    k = np.arange(K_IMU)[:, None]
    nan = float("nan")
    return TelemetryEpoch(
        t_s=t_s,
        lat_rad=lat,
        lon_rad=lon,
        h_m=h,
        alt_msl_m=h - GEOID_M,
        h_above_ltp_m=h - LTP_H_M,
        v_n_mps=v_n,
        q_nb=np.asarray(geo.euler_to_quat(roll, pitch, yaw)),
        roll_rad=roll,
        pitch_rad=pitch,
        yaw_rad=yaw,
        w_b_radps=np.array([0.025 * math.cos(0.5 * t_s), 0.0, 0.01 * math.cos(t_s)]),
        sigma_ned_m=np.array([0.6, 0.7, 1.1]) + 0.3 * coast_s,
        gbas_available=available,
        gbas_lat_rad=lat + noise[0] / r_n if available else nan,
        gbas_lon_rad=lon + noise[1] / (r_e * math.cos(lat0)) if available else nan,
        gbas_h_m=h + noise[2] if available else nan,
        gbas_alt_msl_m=h + noise[2] - GEOID_M if available else nan,
        gbas_sigma_vert_m=1.3 if available else nan,
        gbas_sigma_lat_m=0.65 if available else nan,
        n_sats=9 if available else 0,
        gbas_fresh=fresh,
        vpl_m=vpl,
        lpl_m=12.0 + coast_s,
        val_m=10.0,
        lal_m=40.0,
        vpl_alert=vpl > 10.0,
        lpl_alert=False,
        imu_accel_mps2=np.array([0.3, 0.1, -9.81]) + 0.01 * k + rng.normal(0.0, 0.01, (K_IMU, 3)),
        imu_gyro_radps=np.array([0.02, -0.001, 0.01])
        + 1e-4 * k
        + rng.normal(0.0, 1e-3, (K_IMU, 3)),
        pos_horiz_ratio=float(abs(noise[0])) if fresh else 0.0,
        pos_vert_ratio=float(abs(noise[1])) if fresh else 0.0,
        fdi_alarm=t_s >= 8.0 - 1e-9,
        excluded_imu=2 if t_s >= 8.5 - 1e-9 else -1,
    )


@pytest.fixture(scope="session")
def epoch_utc() -> datetime:
    """The scenario epoch of the synthetic approach."""
    return EPOCH_UTC


@pytest.fixture(scope="session")
def epochs() -> list[TelemetryEpoch]:
    """The synthetic approach, 121 epochs at 10 Hz (seeded)."""
    rng = np.random.default_rng(8)
    return [_epoch(round(i * DT_S, 10), rng) for i in range(N_EPOCHS)]


@pytest.fixture()
def free_udp_port() -> int:
    """A loopback UDP port free at the time of asking (bind to port 0)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="session")
def receiver_cmd() -> list[str]:
    """The command that starts the separate pymavlink receiver process."""
    return [sys.executable, str(RECEIVER)]
