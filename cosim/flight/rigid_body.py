"""The truth at any point of the airframe: the rigid-body lever-arm relation (Groves 2nd ed. eq. 2.174; docs/truth.md).

An IMU at body position ``r`` from the CG senses, on a rigid airframe, the same inertial rate
``ω_ib`` as at the CG and the specific force (Groves, 2nd ed., eq. 2.174-type lever-arm relation)

    f_r = f_CG + ω̇_ib × r + ω_ib × (ω_ib × r) = f_CG + ω̇_ib × r + (ω ωᵀ − |ω|² I) r      (eq. L1)

and over one IMU interval, with JSBSim's sub-step sums of the truth (``cosim.flight.flight`` eq.
T4–T5: ``Δω = ∫ω̇ dt``, ``W = ∫ω ωᵀ dt``)

    Δv_r = Δv_CG + Δω × r + (W − tr(W) I) r                                             (eq. L2)

which is exact for a point fixed over the interval. The point is fixed to the structure, not to
the CG: ``r = C_bs (p − p_cg(t))`` follows the CG as the fuel burns
(:func:`cosim.installation.structural_to_body_m`, the CG of each sample). The relative motion
that adds (``2 ω × ṙ``, with ṙ the CG's drift, < 1e-4 m/s on an approach) is below 1e-5 m/s²
and left out.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosim.flight.truth import TruthBlock
from cosim.installation import structural_to_body_m

Array = NDArray[np.float64]


def lever_arms_b_m(truth: TruthBlock, location_structural_m: ArrayLike) -> Array:
    """(K, T, 3) body-axis positions [m] from the CG of the points ``(K, 3)`` (structural [m])
    at each sample (the CG of the sample)."""
    p = np.asarray(location_structural_m, dtype=np.float64).reshape(-1, 1, 3)
    return structural_to_body_m(p, truth.cg_structural_m[None])


def _ww_matrix(ww: Array) -> Array:
    """(..., 3, 3) symmetric matrices from their (..., 6) entries xx, yy, zz, xy, xz, yz."""
    xx, yy, zz, xy, xz, yz = np.moveaxis(ww, -1, 0)
    return np.stack(
        [np.stack([xx, xy, xz], -1), np.stack([xy, yy, yz], -1), np.stack([xz, yz, zz], -1)], -2
    )


def increments_at(truth: TruthBlock, location_structural_m: ArrayLike) -> Array:
    """(K, T, 3) true velocity increments ``Δv_r`` [m/s] (body axes) at K points of the airframe.

    eq. L2 from the truth's sub-step sums. The angle increments are the CG's
    (``truth.dtheta_b_rad``): a rigid airframe turns as one.

    Parameters
    ----------
    truth : the samples (row 0 of a flight is zero: its increments stay zero).
    location_structural_m : (K, 3) the points in the structural frame (x aft, y right, z up) [m].
    """
    r = lever_arms_b_m(truth, location_structural_m)  # (K, T, 3)
    W = _ww_matrix(truth.ww_ib_b_rad2ps)  # (T, 3, 3)
    trace = np.trace(W, axis1=-2, axis2=-1)
    centripetal = np.einsum("tij,ktj->kti", W, r) - trace[None, :, None] * r
    return truth.dv_b_mps[None] + np.cross(truth.dw_ib_b_radps[None], r) + centripetal


def specific_force_at(truth: TruthBlock, location_structural_m: ArrayLike) -> Array:
    """(K, T, 3) specific force ``f_r`` [m/s²] (body axes) at K points at each sample (eq. L1)."""
    r = lever_arms_b_m(truth, location_structural_m)
    w = truth.w_ib_b_radps[None]
    return (
        truth.f_b_mps2[None]
        + np.cross(truth.w_dot_ib_b_radps2[None], r)
        + np.cross(w, np.cross(w, r))
    )
