"""The error state of the navigator's filter: its layout, and the IMU bias states in it.

The 15 navigation states, the 3 GBAS fix-error states (``cosim.nav.ekf``), then, for an IMU
triad with both a turn-on bias and a Gauss–Markov bias, three random-constant turn-on states
(:class:`StateLayout`). :func:`bias_priors` chooses the states of a triad, and
:class:`BiasEstimates` holds the estimates the navigator removes from the raw increments: the
Gauss–Markov part follows its mean (``e^{−Δt/τ}``), the turn-on part is held.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosim.nav._kernels.ekf import N_NAV_STATES, N_STATES

if TYPE_CHECKING:
    from cosim.nav.params import InitialSigmas
    from cosim.sensors.imu_model import SensorErrorModel

Array = NDArray[np.float64]

POS, VEL, ATT, BA, BG = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
FIX = slice(15, 18)


STATE_NAMES = (
    "dp_N_m", "dp_E_m", "dp_D_m",
    "dv_N_mps", "dv_E_mps", "dv_D_mps",
    "psi_N_rad", "psi_E_rad", "psi_D_rad",
    "dba_x_mps2", "dba_y_mps2", "dba_z_mps2",
    "dbg_x_radps", "dbg_y_radps", "dbg_z_radps",
    "de_N_m", "de_E_m", "de_D_m",
)  # fmt: skip
TURN_ON_NAMES = (
    ("db0a_x_mps2", "db0a_y_mps2", "db0a_z_mps2"),
    ("db0g_x_radps", "db0g_y_radps", "db0g_z_radps"),
)


@dataclass(frozen=True)
class StateLayout:
    """The size of the error state and where its turn-on bias states are.

    ``accel_turn_on`` / ``gyro_turn_on``: the index of the first of the three turn-on states of
    the accelerometer / gyro triad, after the 18 (accelerometer first), or −1 when that triad
    has none. ``StateLayout()`` is the 18-state filter.
    """

    accel_turn_on: int = -1
    gyro_turn_on: int = -1

    @classmethod
    def of(cls, accel: bool, gyro: bool) -> StateLayout:
        """The layout with turn-on states for the accelerometers and/or the gyros."""
        a = N_STATES if accel else -1
        return cls(a, (N_STATES + 3 * accel) if gyro else -1)

    @property
    def n(self) -> int:
        """Number of error states (18, 21 or 24)."""
        return N_STATES + 3 * (self.accel_turn_on >= 0) + 3 * (self.gyro_turn_on >= 0)

    @property
    def names(self) -> tuple[str, ...]:
        """The state names in order (:data:`STATE_NAMES`, then the turn-on states)."""
        extra = [TURN_ON_NAMES[0]] * (self.accel_turn_on >= 0)
        extra += [TURN_ON_NAMES[1]] * (self.gyro_turn_on >= 0)
        return STATE_NAMES + tuple(name for triad in extra for name in triad)

    @classmethod
    def of_initial(cls, initial: InitialSigmas) -> StateLayout:
        """The layout of a navigator with these initial sigmas (turn-on states where given)."""
        return cls.of(
            initial.accel_turn_on_mps2 is not None, initial.gyro_turn_on_radps is not None
        )

    def initial_covariance(self, P0: ArrayLike, initial: InitialSigmas, n_runs: int) -> Array:
        """``P (R, n, n)``: ``P0`` of the 15 navigation states ((15, 15) or (R, 15, 15)), an
        identity placeholder for the fix-error block (set at a run's first fix, decoupled) and
        the turn-on states uncorrelated with σ from ``initial``."""
        m = N_NAV_STATES
        P = np.zeros((n_runs, self.n, self.n))
        P[:, :m, :m] = np.broadcast_to(np.asarray(P0, dtype=np.float64), (n_runs, m, m))
        P[:, FIX, FIX] = np.eye(3)
        for first, sigma in (
            (self.accel_turn_on, initial.accel_turn_on_mps2),
            (self.gyro_turn_on, initial.gyro_turn_on_radps),
        ):
            if first >= 0 and sigma is not None:
                P[:, first : first + 3, first : first + 3] = np.diag(np.square(sigma))
        return P

    def navigation_covariance(self, P: Array, out: Array | None = None) -> Array:
        """``(R, 15, 15)`` of the navigation errors with the biases summed, ``T P Tᵀ``
        (:meth:`summing`); the 15 × 15 block itself without turn-on states. Written into
        ``out`` when given (the simulation loop's per-epoch record), else a new array."""
        if self.n == N_STATES:
            block = P[:, :N_NAV_STATES, :N_NAV_STATES]
        else:
            T = self.summing()
            block = T @ P @ T.T
        if out is None:
            return block.copy() if self.n == N_STATES else block
        out[...] = block
        return out

    def summing(self) -> Array:
        """``T (15, n)``: the 15 navigation errors with the biases summed, ``δb + δb0``, from
        the error state (``T P Tᵀ`` their covariance, cross terms included)."""
        T = np.zeros((N_NAV_STATES, self.n))
        T[:, :N_NAV_STATES] = np.eye(N_NAV_STATES)
        for first, rows in ((self.accel_turn_on, BA), (self.gyro_turn_on, BG)):
            if first >= 0:
                T[rows, first : first + 3] = np.eye(3)
        return T

    def with_turn_on(self, F: ArrayLike, G: ArrayLike) -> tuple[Array, Array]:
        """``F (R, n, n)``, ``G (R, n, 12)`` from the 15-state :func:`error_dynamics`: a turn-on
        bias drives ``δv`` / ``ψ`` as the Gauss–Markov bias does (``F_va``, ``F_ψg`` = −C_nb
        copied to its columns), its rows are zero (a random constant, no noise); the fix-error
        rows and columns are zero here (:func:`fix_error_discrete`)."""
        F15, G15 = np.asarray(F, dtype=np.float64), np.asarray(G, dtype=np.float64)
        R, m = F15.shape[0], N_NAV_STATES
        Fn, Gn = np.zeros((R, self.n, self.n)), np.zeros((R, self.n, 12))
        Fn[:, :m, :m], Gn[:, :m] = F15, G15
        for first, rows, cols in ((self.accel_turn_on, VEL, BA), (self.gyro_turn_on, ATT, BG)):
            if first >= 0:
                Fn[:, rows, first : first + 3] = F15[:, rows, cols]
        return Fn, Gn


def bias_priors(triad: SensorErrorModel) -> tuple[Array, Array | None]:
    """The prior σ (3,) of a triad's bias state and of its turn-on states (None: none).

    A triad with both a Gauss–Markov part and a turn-on bias gets turn-on states (σ the turn-on
    sigma) beside its Gauss–Markov state (σ the stationary sigma). With only one of them the
    bias state holds it (a missing Gauss–Markov part makes it a random constant: the navigator
    takes τ = ∞ there), σ ``hypot(gm, turn-on)``, which is the 18-state filter of an IMU without
    a turn-on bias.
    """
    gm = np.broadcast_to(triad.gm_sigma_u, (3,)).copy()
    b0 = np.broadcast_to(triad.bias_sigma_u, (3,)).copy()
    if np.any(b0 > 0.0) and np.any(gm > 0.0):
        if not (np.all(b0 > 0.0) and np.all(gm > 0.0)):
            raise ValueError(
                f"{triad.sensor.value} error model: turn-on sigma {b0} and Gauss–Markov sigma "
                f"{gm}: need both > 0 on every axis, or one of them 0 on every axis"
            )
        return gm, b0
    return np.hypot(gm, b0), None


class BiasEstimates:
    """The navigator's bias estimates of ``R`` runs, body axes: ``gm_a``, ``gm_g`` (R, 3) the
    Gauss–Markov states' (m/s², rad/s; corrected in place by the feedback kernel) and the
    turn-on states' of the ``layout`` (zero where it has none)."""

    def __init__(self, n_runs: int, layout: StateLayout) -> None:
        self.layout = layout
        self.gm_a, self.gm_g = np.zeros((n_runs, 3)), np.zeros((n_runs, 3))
        self._b0 = (
            (layout.accel_turn_on, np.zeros((n_runs, 3))),
            (layout.gyro_turn_on, np.zeros((n_runs, 3))),
        )

    def removed(self) -> tuple[Array, Array]:
        """The gyro and accelerometer biases the navigator removes (R, 3): the Gauss–Markov
        estimates plus the turn-on estimates where the filter has them (not copies)."""
        (ia, b0_a), (ig, b0_g) = self._b0
        return (self.gm_g if ig < 0 else self.gm_g + b0_g), (
            self.gm_a if ia < 0 else self.gm_a + b0_a
        )

    def correct_turn_on(self, x: Array, accepted: NDArray[np.bool_]) -> None:
        """Closed loop: ``b̂0 −= δb0`` of the accepted runs from the error estimate ``x (R, n)``."""
        for first, b0 in self._b0:
            if first >= 0:
                b0[accepted] -= x[accepted, first : first + 3]
