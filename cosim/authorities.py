"""Published numbers the code relies on, each written once (ground floor: imports nothing of cosim).

Every other module takes these values from here, and ``tests/foundation/test_authorities.py``
checks them against their source in physical units.

K multipliers
    The CAT I fault-free missed-detection and H1 multipliers by the number of reference
    receivers M (ICAO Annex 10 Vol. I App. B 3.6.5.5 protection levels; RTCA DO-253). M = 1 has
    no H1 hypothesis (no ``K_md``).
The paper's Table I
    Grosch, Belabbas & Meurer (NAVITEC 2010) Table I, "simulation parameters of the gyroscope and
    accelerometer error models", as printed::

        Sensor     σ_w              σ_b1             τ
        Gyro       0.05 [°/hr]      360 [°/sec]      300 [sec]
        Acceler.   1e-3 [g]         2.4e-3 [g]       100 [sec]

    The printed units cannot all be right (a gyro Gauss–Markov sigma of 360 °/s is not a MEMS
    gyro, a white noise of 0.05 °/h is a navigation-grade one). cosim reads σ_w as a noise
    density and σ_b1 per hour: gyro 0.05 °/s/√Hz (ARW 3 °/√h), 360 °/h = 0.1 °/s; accelerometer
    1 mg/√Hz (VRW 0.59 m/s/√h), 2.4 mg. The paper's text (section III.A and Fig. 1–2) uses
    σ_b1 = 1.2 mg for the accelerometer; that is the default scenario's value, and the table's
    2.4 mg is the ``edve-rwy26-outages-table-i`` scenario's.
The paper's Fig. 1
    The Kolmogorov forward equation of b1 integrated over 5 s from a centred Gaussian initial
    density of standard deviation 1e-3 m/s², with τ = 100 s and σ_b1 = 1.2 mg.
"""

from __future__ import annotations

from dataclasses import dataclass

# --- Annex 10 / DO-253: K multipliers for CAT I by the number of reference receivers M --------

K_FFMD = {1: 6.86, 2: 5.762, 3: 5.81, 4: 5.847}
K_MD = {2: 2.935, 3: 2.898, 4: 2.878}


# --- the paper ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class ImuTable:
    """An IMU error table in the scenario's units (``[imu.gyro]``, ``[imu.accel]``)."""

    gyro_noise_density_dps_rthz: float
    gyro_gm_sigma_dph: float
    gyro_gm_tau_s: float
    accel_noise_density_mg_rthz: float
    accel_gm_sigma_mg: float
    accel_gm_tau_s: float


PAPER_TABLE_I = ImuTable(
    gyro_noise_density_dps_rthz=0.05,
    gyro_gm_sigma_dph=360.0,
    gyro_gm_tau_s=300.0,
    accel_noise_density_mg_rthz=1.0,
    accel_gm_sigma_mg=2.4,
    accel_gm_tau_s=100.0,
)
PAPER_TEXT_ACCEL_GM_SIGMA_MG = 1.2  # section III.A and Fig. 1-2 (the table prints 2.4 mg)
PAPER_FIG1_B1_0_SIGMA_MPS2 = 1e-3  # initial b1 ~ N(0, (1e-3 m/s²)²)
PAPER_FIG1_T_S = 5.0  # integration time of Fig. 1
