"""The loop's output epochs in chunks: the navigator's raw estimate is kept at each epoch, and
what is formed from it alone is formed for a whole chunk of epochs at once.

At each output epoch the loop keeps the IMU point's estimate, the attitude, the navigation
covariance, the antenna lever arm and the fix row's and whether a fix was applied (:meth:`EpochChunk.take`, a few
copies). :meth:`EpochChunk.flush` then forms, for every epoch of the chunk in one go, the CG
estimate and its MSE, the antenna covariance (:mod:`cosim.nav.estimate`), the alert limits at
the estimate (``cosim.sim.AlertLimits``) and the integrity monitor's epochs in turn
(``IntegrityMonitor.steps``), and records them. None of these feeds back into the navigator, and
each is the same element-wise operation it is at a single epoch, so a chunk of any length gives
bit-identical records; a hook (telemetry) reads them once a chunk is recorded.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from cosim.nav import estimate
from cosim.nav.ekf import N_NAV_STATES
from cosim.nav.navigator import Navigator
from cosim.sensors.gbas import GbasGeometry
from cosim.series import Recorder

if TYPE_CHECKING:
    from cosim.sim import Stages

Array = NDArray[np.float64]

CHUNK_RUN_EPOCHS = 4096  # run·epochs a chunk holds: 10.6 MB of 18-state covariances, small beside
# the records (R = 250: 300 MB); a campaign chunk of 250 runs flushes every 16 epochs, not each


def chunk_epochs(n_runs: int, n_epochs: int) -> int:
    """The epochs of a chunk for ``n_runs`` runs (at least 1, at most ``n_epochs``)."""
    return max(1, min(n_epochs, CHUNK_RUN_EPOCHS // n_runs))


class EpochChunk:
    """The raw estimate of ``R`` runs at up to ``size`` consecutive output epochs."""

    def __init__(self, n_runs: int, size: int) -> None:
        self.size, self.n, self.e0 = size, 0, 0
        self.t_s, self.gbas_j = np.empty(size), np.empty(size, np.int64)
        self.lat, self.lon, self.h = (np.empty((size, n_runs)) for _ in range(3))
        self.v, self.q = np.empty((size, n_runs, 3)), np.empty((size, n_runs, 4))
        self.P = np.empty((size, n_runs, N_NAV_STATES, N_NAV_STATES))
        self.lever_b_m, self.lever_jac = np.empty((size, 3)), np.empty((size, n_runs, 3))
        self.accepted = np.empty((size, n_runs), bool)

    def take(self, e: int, t_s: float, j: int, nav: Navigator, accepted: NDArray[np.bool_]) -> bool:
        """Keep output epoch ``e`` (at ``t_s``, GBAS epoch ``j`` the latest) after its update;
        returns whether the chunk is full."""
        k = self.n
        if k == 0:
            self.e0 = e
        st, lever_b = nav.raw_state
        self.t_s[k], self.gbas_j[k] = t_s, j
        self.lat[k], self.lon[k], self.h[k] = st.lat_rad, st.lon_rad, st.h_m
        self.v[k], self.q[k] = st.v_n_mps, st.q_nb
        nav.put_P(self.P[k])
        self.lever_b_m[k], self.lever_jac[k] = lever_b, nav.jacobian_lever_arm_n_m
        self.accepted[k] = accepted
        self.n = k + 1
        return self.n == self.size

    def flush(self, rec: Recorder, stages: Stages, g: GbasGeometry) -> None:
        """Form and record the chunk's epochs."""
        n, e0 = self.n, self.e0
        P, j, l_j = self.P[:n], self.gbas_j[:n], self.lever_jac[:n]
        l_n = estimate.lever_arm_n_m(self.q[:n], self.lever_b_m[:n, None, :])
        var_psi = P[:, :, 8, 8]
        lat, lon, h, l_bar = estimate.cg_position(
            self.lat[:n], self.lon[:n], self.h[:n], l_n, var_psi
        )
        val, lal = stages.alert_limits.at_point(lat, lon, h, l_bar)
        pl, alert, _ = stages.monitor.steps(
            self.t_s[:n],
            self.accepted[:n],
            np.stack([g.vpl_m[j], g.lpl_m[j]], axis=-1)[:, None, :],
            np.stack([g.sigma_vert_m[j], g.sigma_lat_m[j]], axis=-1)[:, None, :],
            P,
            l_n,
            l_j,
            np.stack([val, lal], axis=-1),
        )
        cov = estimate.position_mse_ned_m2(P, l_n, l_j)
        rec.put_epochs(
            slice(e0, e0 + n),
            (lat, lon, h, self.v[:n], self.q[:n]),
            (cov, np.sqrt(var_psi), estimate.antenna_covariance_ned_m2(P, l_j)),
            (pl, alert, stages.monitor.method),
            (val, lal),
        )
        self.n = 0
