"""Where the scenario's sensors sit on the airframe, in the loop's terms: the GNSS antenna and
the IMUs in the structural frame (``cosim.installation``), their lever arms from the CG (which
moves as fuel burns) in body axes, and the true antenna position along a flight.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cosim import geo
from cosim.flight import TruthBlock, increments_at
from cosim.installation import imu_mounts, structural_to_body_m
from cosim.scenario import Scenario

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Installed:
    """Where the scenario's sensors sit (``[aircraft]`` model and imu_set, :mod:`cosim.installation`).

    Attributes
    ----------
    antenna_structural_m : (3,) the GNSS antenna, structural frame (x aft, y right, z up) [m].
    imu_structural_m : (K, 3) the IMUs, structural frame [m]; None: every IMU at the CG.
    """

    antenna_structural_m: Array | None  # None: at the CG ([aircraft] antenna_at_cg)
    imu_structural_m: Array | None

    @classmethod
    def from_scenario(cls, sc: Scenario) -> Installed:
        inst = sc.aircraft.resolved
        mounts = imu_mounts(inst, sc.aircraft.imu_set, sc.imu.count)
        imus = None if mounts is None else np.stack([m.structural_m for m in mounts])
        antenna = None if sc.aircraft.antenna_at_cg else inst.gnss_antenna.structural_m
        return cls(antenna, imus)

    def imu_increments(self, blk: TruthBlock) -> Array:
        """The true velocity increments at each IMU: (T, 3) at the CG, or (K, T, 3)."""
        return (
            blk.dv_b_mps
            if self.imu_structural_m is None
            else increments_at(blk, self.imu_structural_m)
        )

    def imu_lever_arms_b_m(self, cg_structural_m: Array) -> Array | None:
        """(K, 3) IMU positions from the CG, body axes [m] (None: at the CG)."""
        if self.imu_structural_m is None:
            return None
        return structural_to_body_m(self.imu_structural_m, cg_structural_m)

    def antenna_b_m(self, cg_structural_m: Array) -> Array:
        """(3,) the antenna from the CG, body axes [m]."""
        return antenna_lever_b_m(self.antenna_structural_m, cg_structural_m)


def antenna_lever_b_m(antenna_structural_m: Array | None, cg_structural_m: Array) -> Array:
    """(..., 3) the GNSS antenna from the CG, body axes [m] (zero when it is at the CG)."""
    if antenna_structural_m is None:
        return np.zeros(np.shape(cg_structural_m))
    out: Array = structural_to_body_m(antenna_structural_m, cg_structural_m)
    return out


def antenna_positions(
    truth: TruthBlock, idx: NDArray[np.int64], antenna_structural_m: Array | None
) -> tuple[Array, Array, Array]:
    """Truth GNSS antenna position at the sample indices: CG + C_nb · lever arm, the lever arm
    from the CG of each sample (it moves as fuel burns)."""
    lever_b = antenna_lever_b_m(antenna_structural_m, truth.cg_structural_m[idx])
    r_n = np.einsum("tij,tj->ti", geo.quat_to_dcm(truth.q_nb[idx]), lever_b)
    return geo.ned_to_lla(r_n, truth.lat_rad[idx], truth.lon_rad[idx], truth.h_m[idx])
