"""Trimming the aircraft on the glide path.

JSBSim's own full trim (``do_trim(1)``) is tried first (it trims the 737 at 140 KCAS, flaps full).
It fails for propeller aircraft such as the c310, whose thrust lags the throttle inside its
iterations ("udot doesn't appear to be trimmable"). The fallback solves the steady-flight
equations itself with the state frozen: for angle of attack α, pitch trim δ_t and throttle δ_T,

    r(α, δ_t, δ_T) = (u̇, ẇ, q̇) = 0  at the commanded CAS and flight-path angle   (eq. R1)

each residual evaluated after JSBSim's propagation is switched off for ``FROZEN_S`` seconds, so
that actuators, engines and propellers settle at the new controls while the state holds; Newton
steps with a finite-difference Jacobian (eq. R2), limited to ``STEP_MAX``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jsbsim
import numpy as np

from cosim.errors import InputError
from cosim.flight.fdm import FT_M, jsbsim_output

FROZEN_S = 3.0
TOLERANCE = np.array([5e-3, 5e-3, 5e-4])  # u̇, ẇ [m/s²], q̇ [rad/s²]
STEP_MAX = np.array([0.05, 0.2, 0.2])  # α [rad], pitch trim, throttle per Newton step
FD_STEP = np.array([1e-3, 1e-3, 1e-3])
MAX_ITERATIONS = 15
_RESIDUALS = ("accelerations/udot-ft_sec2", "accelerations/wdot-ft_sec2")


def trim(fdm: Any, set_ic: Callable[[float | None], None], what: str) -> None:
    """Trim ``fdm`` at the initial conditions ``set_ic(alpha_rad or None)`` sets.

    ``set_ic`` sets position, heading, CAS and flight-path angle (and α if given); ``what``
    names them for the error message.

    Raises
    ------
    InputError
        Neither JSBSim's trim nor the frozen-state Newton trim converges: the message says
        which initial conditions to change.
    """
    set_ic(None)
    fdm.run_ic()
    try:
        with jsbsim_output():  # JSBSim prints its trim diagnostics on C stdout
            fdm.do_trim(1)
        return
    except (jsbsim.TrimFailureError, RuntimeError):
        pass
    x = _newton(fdm, set_ic)
    if x is None:
        raise InputError(
            f"trim failed (JSBSim's and the frozen-state trim) for {what}; change the "
            "installation's approach.speed_kcas or approach.flaps_norm (a scenario: "
            "[aircraft.installation.approach]) or aircraft.start_distance_m / "
            "start_height_offset_m"
        )
    _apply(fdm, set_ic, x)


def _n_engines(fdm: Any) -> int:
    return int(fdm.get_propulsion().get_num_engines())


def _apply(fdm: Any, set_ic: Callable[[float | None], None], x: np.ndarray) -> None:
    set_ic(float(x[0]))
    fdm.run_ic()
    fdm["fcs/pitch-trim-cmd-norm"] = float(x[1])
    fdm["fcs/elevator-cmd-norm"] = 0.0
    for i in range(_n_engines(fdm)):
        fdm[f"fcs/throttle-cmd-norm[{i}]"] = float(x[2])


def _residual(fdm: Any, set_ic: Callable[[float | None], None], x: np.ndarray) -> np.ndarray:
    """eq. R1 at ``x = (α, δ_t, δ_T)`` with the state frozen."""
    _apply(fdm, set_ic, x)
    fdm["simulation/models/FGPropagate/enabled"] = 0
    try:
        for _ in range(int(FROZEN_S / fdm.get_delta_t())):
            fdm.run()
        u_dot, w_dot = (fdm[p] * FT_M for p in _RESIDUALS)
        return np.array([u_dot, w_dot, fdm["accelerations/qdot-rad_sec2"]])
    finally:
        fdm["simulation/models/FGPropagate/enabled"] = 1


def _newton(fdm: Any, set_ic: Callable[[float | None], None]) -> np.ndarray | None:
    """Solve eq. R1 by Newton steps (eq. R2: J δx = −r); ``None`` if it does not converge."""
    x = np.array([0.05, 0.0, 0.5])
    lo, hi = np.array([-0.3, -1.0, 0.0]), np.array([0.4, 1.0, 1.0])
    for _ in range(MAX_ITERATIONS):
        r = _residual(fdm, set_ic, x)
        if not np.all(np.isfinite(r)):
            return None
        if np.all(np.abs(r) < TOLERANCE):
            return x
        J = np.empty((3, 3))
        for j in range(3):
            xp = x.copy()
            xp[j] += FD_STEP[j]
            J[:, j] = (_residual(fdm, set_ic, xp) - r) / FD_STEP[j]
        try:
            dx = np.linalg.solve(J, -r)  # eq. R2
        except np.linalg.LinAlgError:
            return None
        x = np.clip(x + np.clip(dx, -STEP_MAX, STEP_MAX), lo, hi)
    return None
