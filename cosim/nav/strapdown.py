"""Strapdown inertial navigation in the local NED frame, batched over runs (paper eq. (3)).

The mechanization integrates the IMU increments ``dtheta = ∫ w_ib^b dt`` and ``dv = ∫ f^b dt``
(each over one IMU interval, in the rotating body frame) into geodetic position, NED velocity and
the body-to-NED quaternion, for ``R`` runs at once:

- attitude: rotation-vector update with the two-sample coning correction that uses the previous
  increment, ``alpha_k = dtheta_k + dtheta_{k-1} × dtheta_k / 12`` (Savage 1998, eq. 7.1.1.1-11;
  Groves eq. 5.97 form), and the rotation of the NED frame ``zeta = w_in^n dt`` (Groves eq. 5.76):
  ``q_k = q(−zeta) ⊗ q_{k-1} ⊗ q(alpha_k)``;
- velocity: rotation and sculling compensation ``dv_b = dv + dtheta × dv / 2 + (dtheta_{k-1} × dv +
  dv_{k-1} × dtheta) / 12`` (Savage eq. 7.2.2.2-22), the NED-frame rotation over the interval
  ``dv_n = (I − [zeta×] / 2) C_nb dv_b`` and the Coriolis/transport and normal-gravity terms at
  the mid-interval velocity (Groves eq. 5.54):
  ``v_k = v_{k-1} + dv_n + (g_n − (2 w_ie^n + w_en^n) × v_mid) dt``;
- position: trapezoidal latitude, longitude and height update (Groves eq. 5.56).

Earth model, gravity and rotations are ``cosim.geo``'s (WGS-84, Somigliana normal gravity with
the height series). The numba kernel ``cosim.nav._kernels.strapdown.mechanize_in_place``
implements these steps, with the scalar forms of ``cosim.geo`` in ``cosim.nav._kernels.scalar``
(the tests check both against ``cosim.geo``).

References: Groves, *Principles of GNSS, Inertial and Multisensor Integrated Navigation
Systems*, 2nd ed. (2013), ch. 5; P. G. Savage, "Strapdown inertial navigation integration
algorithm design", J. Guid. Control Dyn. 21(1–2), 1998; the paper, eq. (3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosim import geo

Array = NDArray[np.float64]


@dataclass(frozen=True)
class NavState:
    """Navigation state of ``R`` runs.

    Attributes
    ----------
    lat_rad, lon_rad : (R,) geodetic latitude and longitude, rad.
    h_m : (R,) WGS-84 ellipsoidal height, m.
    v_n_mps : (R, 3) velocity over the earth in NED, m/s.
    q_nb : (R, 4) body -> NED attitude quaternion, Hamilton, scalar first.
    """

    lat_rad: Array
    lon_rad: Array
    h_m: Array
    v_n_mps: Array
    q_nb: Array

    @property
    def runs(self) -> int:
        """Number of runs ``R``."""
        return int(self.lat_rad.shape[0])

    @classmethod
    def from_arrays(
        cls,
        lat_rad: ArrayLike,
        lon_rad: ArrayLike,
        h_m: ArrayLike,
        v_n_mps: ArrayLike,
        q_nb: ArrayLike,
    ) -> NavState:
        """Build a state from (broadcastable) arrays; scalars and ``(3,)``/``(4,)`` give ``R = 1``."""
        lat = np.atleast_1d(np.asarray(lat_rad, dtype=np.float64))
        v = np.asarray(v_n_mps, dtype=np.float64).reshape(-1, 3)
        q = np.asarray(q_nb, dtype=np.float64).reshape(-1, 4)
        n_runs = max(lat.shape[0], v.shape[0], q.shape[0])
        return cls(
            lat_rad=np.ascontiguousarray(np.broadcast_to(lat, (n_runs,))),
            lon_rad=np.ascontiguousarray(
                np.broadcast_to(np.atleast_1d(lon_rad), (n_runs,)), np.float64
            ),
            h_m=np.ascontiguousarray(np.broadcast_to(np.atleast_1d(h_m), (n_runs,)), np.float64),
            v_n_mps=np.ascontiguousarray(np.broadcast_to(v, (n_runs, 3))),
            q_nb=np.ascontiguousarray(np.broadcast_to(geo.quat_normalize(q), (n_runs, 4))),
        )

    def take(self, runs: ArrayLike) -> NavState:
        """The sub-batch of the given run positions."""
        i = np.asarray(runs)
        return NavState(
            self.lat_rad[i], self.lon_rad[i], self.h_m[i], self.v_n_mps[i], self.q_nb[i]
        )
