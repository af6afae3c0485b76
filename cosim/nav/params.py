"""The navigator's parameters from a scenario, and its initial state (a documented alignment).

:class:`NavigatorParams` is everything ``cosim.nav.navigator.Navigator`` needs besides its
initial state: the fused IMU noise model it assumes, the covariance rate, the χ² gate, the GNSS
lever arm, the initial sigmas and the fix-error correlation time.

Initialisation: the approach starts with an aligned, GBAS-initialised navigator;
:func:`initial_state_from_truth` takes the truth at ``t0`` and adds seeded Gaussian position,
velocity and attitude errors with the configured sigmas (``[navigator] init_*``); the bias
estimates start at zero with the IMU's stationary Gauss–Markov sigma as uncertainty, and, for a
triad with a turn-on bias, its turn-on states with the turn-on sigma (``cosim.nav.ekf``: a
random constant beside the Gauss–Markov state; a triad without a Gauss–Markov part carries the
turn-on bias in its bias state, with τ = ∞).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosim import geo
from cosim.nav.error_state import bias_priors
from cosim.nav.strapdown import NavState
from cosim.rng import Source, generator
from cosim.sensors.imu_model import ImuErrorModel

if TYPE_CHECKING:
    from cosim.scenario import Scenario

Array = NDArray[np.float64]


def _axes(x: ArrayLike) -> Array:
    """A per-axis parameter as ``(3,)``."""
    return np.broadcast_to(np.asarray(x, dtype=np.float64), (3,)).copy()


@dataclass(frozen=True)
class InitialSigmas:
    """One-sigma initial errors of the navigator (all (3,)).

    ``pos_ned_m`` (m), ``vel_ned_mps`` (m/s), ``att_rad`` (ψ about N, E, D), ``accel_bias_mps2``
    and ``gyro_bias_radps`` (body axes, the bias states; the bias estimates start at zero);
    ``accel_turn_on_mps2`` / ``gyro_turn_on_radps`` the turn-on bias states' σ, None: the filter
    has none for that triad (``cosim.nav.ekf.StateLayout``).
    """

    pos_ned_m: Array
    vel_ned_mps: Array
    att_rad: Array
    accel_bias_mps2: Array
    gyro_bias_radps: Array
    accel_turn_on_mps2: Array | None = None
    gyro_turn_on_radps: Array | None = None

    def covariance(self) -> Array:
        """The diagonal initial covariance ``P0 (15, 15)`` of the navigation states (without the
        turn-on states, which the navigator adds)."""
        d = np.concatenate(
            [
                self.pos_ned_m,
                self.vel_ned_mps,
                self.att_rad,
                self.accel_bias_mps2,
                self.gyro_bias_radps,
            ]
        )
        return np.diag(np.asarray(d, dtype=np.float64) ** 2)


@dataclass(frozen=True)
class NavigatorParams:
    """Everything the navigator needs besides its initial state.

    Attributes
    ----------
    imu : the fused IMU's error model the filter assumes (per body axis,
        ``cosim.nav.fusion.fused_error_model``).
    covariance_rate_hz : covariance propagation rate, Hz.
    gate_probability : χ² gate probability of the 3-D position innovation.
    lever_arm_b_m : (3,) GNSS antenna position from the navigation reference point (the CG, to
        which the fused IMU output is referred), body axes, m.
    initial : initial one-sigma errors.
    fix_error_tau_s : correlation time of the GBAS fix errors the filter models, s (0: white).
    heading_aid_sigma_rad : σ of the heading aid's (white) measurement errors, rad.
    """

    imu: ImuErrorModel
    covariance_rate_hz: float
    gate_probability: float
    lever_arm_b_m: Array
    initial: InitialSigmas
    fix_error_tau_s: float = 0.0
    heading_aid_sigma_rad: float = math.radians(2.0)

    @classmethod
    def from_scenario(
        cls, scenario: Scenario, fused_model: ImuErrorModel, *, antenna_b_m: ArrayLike
    ) -> NavigatorParams:
        """From the scenario's ``[navigator]`` section, the fused IMU model and the GNSS antenna's
        lever arm ``antenna_b_m`` (3,) from the CG, body axes [m] (the aircraft's installation at
        the flight's CG: ``cosim.installation.structural_to_body_m``).

        ``fused_model`` is ``cosim.nav.fusion.fused_error_model(...)`` of all K IMUs (parameters
        ``(3,)``). The bias states start with the stationary Gauss–Markov sigma and, where the
        triad has a turn-on bias, turn-on states with its sigma
        (:func:`cosim.nav.error_state.bias_priors`).
        """
        nav = scenario.navigator
        ba, ba0 = bias_priors(fused_model.accel)
        bg, bg0 = bias_priors(fused_model.gyro)
        return cls(
            imu=fused_model,
            covariance_rate_hz=float(nav.covariance_rate_hz),
            gate_probability=float(nav.gate_probability),
            lever_arm_b_m=np.asarray(antenna_b_m, dtype=np.float64).reshape(3),
            initial=InitialSigmas(
                pos_ned_m=np.full(3, nav.init_pos_sigma_m),
                vel_ned_mps=np.full(3, nav.init_vel_sigma_mps),
                att_rad=np.radians(np.asarray(nav.init_att_sigma_deg, dtype=np.float64)),
                accel_bias_mps2=ba,
                gyro_bias_radps=bg,
                accel_turn_on_mps2=ba0,
                gyro_turn_on_radps=bg0,
            ),
            fix_error_tau_s=float(nav.fix_error_tau_s),
            heading_aid_sigma_rad=math.radians(nav.heading_aid_sigma_deg),
        )


def initial_state_from_truth(
    lat_rad: float,
    lon_rad: float,
    h_m: float,
    v_n_mps: ArrayLike,
    q_nb: ArrayLike,
    runs: int | ArrayLike,
    seed: int,
    sigmas: InitialSigmas,
    draw: bool = True,
) -> tuple[NavState, Array]:
    """Initial estimate = truth + seeded Gaussian errors, and its covariance.

    Each run draws ``[δp_n, δv_n, ψ]`` (9 standard normals scaled by ``sigmas``) from its own
    stream ``cosim.rng.generator(seed, run, Source.NAV_INIT)``, so run i is the same whatever
    the batch. The attitude error is applied as ``Ĉ_nb = exp([ψ×]) C_nb``.

    Parameters
    ----------
    lat_rad, lon_rad, h_m : true position at t0 (rad, rad, m ellipsoidal).
    v_n_mps : (3,) true NED velocity, m/s.     q_nb : (4,) true attitude.
    runs : number of runs R (runs 0 … R−1) or (R,) global run indices.
    seed : scenario seed.                       sigmas : the one-sigma initial errors.
    draw : False starts every run at the truth (the counterfactual without initial errors);
        the covariance is the same.

    Returns
    -------
    state : NavState of the R runs.             P0 : (15, 15) initial covariance.
    """
    idx = np.arange(int(runs)) if isinstance(runs, int | np.integer) else np.asarray(runs)
    scale = np.concatenate([sigmas.pos_ned_m, sigmas.vel_ned_mps, sigmas.att_rad])
    e = np.stack([generator(seed, int(i), Source.NAV_INIT).standard_normal(9) for i in idx])
    e = e * scale if draw else np.zeros_like(e)
    n_runs = idx.shape[0]
    R_N, R_E = geo.radii_of_curvature(lat_rad)
    lat = np.full(n_runs, lat_rad) + e[:, 0] / (R_N + h_m)
    lon = np.full(n_runs, lon_rad) + e[:, 1] / ((R_E + h_m) * np.cos(lat_rad))
    h = np.full(n_runs, h_m) - e[:, 2]
    v = np.asarray(v_n_mps, dtype=np.float64) + e[:, 3:6]
    q = geo.quat_normalize(geo.quat_multiply(geo.rotvec_to_quat(e[:, 6:9]), np.asarray(q_nb)))
    return NavState.from_arrays(lat, lon, h, v, q), sigmas.covariance()
