"""The flight's truth record: samples at the IMU rate, and its table form.

A :class:`TruthBlock` holds ``T`` consecutive samples ``t_k`` of one flight; :class:`Truth` is the
whole flight (``t_0 = 0`` to ``duration_s``). Row ``k`` of the increments ``dtheta_b_rad`` and
``dv_b_mps`` is the integral over ``(t_{k-1}, t_k]`` of the inertial body rate and of the specific
force at the CG, in the rotating body frame, as a real IMU outputs them (row 0 of a flight is
zero). ``dw_ib_b_radps`` and ``ww_ib_b_rad2ps`` (the integrals of ω̇ and of ω ωᵀ) and the CG's
place in the structural frame make the increments of an IMU anywhere on the airframe derivable
(:func:`cosim.flight.rigid_body.increments_at`).

``truth_to_table`` gives the ``truth.parquet`` columns of docs/contracts.md first, then extra columns (the
quaternion, the increments, air data, deviations) so that ``truth_from_table`` gives the record
back; angles in the table are degrees only where the column name says ``_deg``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from cosim import geo

Array = NDArray[np.float64]

# docs/contracts.md, run directory, truth.parquet (the contract; never rename)
TRUTH_COLUMNS = (
    "t_s",
    "lat_deg",
    "lon_deg",
    "h_m",
    "vn_mps",
    "ve_mps",
    "vd_mps",
    "roll_deg",
    "pitch_deg",
    "yaw_deg",
    "fx_mps2",
    "fy_mps2",
    "fz_mps2",
    "wx_radps",
    "wy_radps",
    "wz_radps",
)

# field -> its table columns beyond the contract (SI, as the field)
_EXTRA = {
    "q_nb": ("qw", "qx", "qy", "qz"),
    "dtheta_b_rad": ("dthetax_rad", "dthetay_rad", "dthetaz_rad"),
    "dv_b_mps": ("dvx_mps", "dvy_mps", "dvz_mps"),
    "w_dot_ib_b_radps2": ("wdotx_radps2", "wdoty_radps2", "wdotz_radps2"),
    "dw_ib_b_radps": ("dwx_radps", "dwy_radps", "dwz_radps"),
    "ww_ib_b_rad2ps": tuple(f"ww{c}_rad2ps" for c in ("xx", "yy", "zz", "xy", "xz", "yz")),
    "cg_structural_m": ("cg_x_m", "cg_y_m", "cg_z_m"),
}
_SCALARS = (
    "airspeed_kcas",
    "gs_mps",
    "alpha_rad",
    "throttle",
    "dist_to_ltp_m",
    "h_above_ltp_m",
    "vert_dev_m",
    "xtrack_dev_m",
)


@dataclass(frozen=True)
class TruthBlock:
    """``T`` consecutive truth samples of a flight (all arrays share the leading axis ``T``).

    Attributes
    ----------
    t_s : (T,) simulated time [s].
    lat_rad, lon_rad : (T,) geodetic latitude and longitude of the CG [rad].
    h_m : (T,) WGS-84 ellipsoidal height of the CG [m].
    v_n_mps : (T, 3) velocity relative to the earth, NED [m/s].
    euler_rad : (T, 3) roll, pitch, yaw (true heading) of body w.r.t. local NED [rad].
    q_nb : (T, 4) the same attitude as a scalar-first quaternion of ``C_nb``.
    f_b_mps2 : (T, 3) specific force at the CG, body axes [m/s²].
    w_ib_b_radps : (T, 3) inertial angular rate, body axes [rad/s].
    w_dot_ib_b_radps2 : (T, 3) its derivative (JSBSim's ω̇_ib^b), body axes [rad/s²].
    dtheta_b_rad : (T, 3) ``∫ w_ib_b dt`` over ``(t_{k-1}, t_k]`` [rad].
    dv_b_mps : (T, 3) ``∫ f_b dt`` over ``(t_{k-1}, t_k]`` at the CG [m/s].
    dw_ib_b_radps : (T, 3) ``∫ ω̇_ib^b dt`` over ``(t_{k-1}, t_k]`` [rad/s].
    ww_ib_b_rad2ps : (T, 6) ``∫ ω ωᵀ dt`` over ``(t_{k-1}, t_k]``: xx, yy, zz, xy, xz, yz
        [rad²/s].
    cg_structural_m : (T, 3) the CG in the structural frame (x aft, y right, z up) [m].
    airspeed_kcas : (T,) calibrated airspeed [kt] (air data, named in knots as flown).
    gs_mps : (T,) ground speed [m/s].
    alpha_rad : (T,) angle of attack [rad].
    throttle : (T,) throttle command of engine 0 (0 … 1).
    dist_to_ltp_m, h_above_ltp_m, vert_dev_m, xtrack_dev_m : (T,) the truth against the FAS
        (``cosim.approach.deviations``: to go to the LTP, above the LTP, above the glide path,
        right of the course) [m].
    on_ground : (T,) bool, weight on wheels.
    """

    t_s: Array
    lat_rad: Array
    lon_rad: Array
    h_m: Array
    v_n_mps: Array
    euler_rad: Array
    q_nb: Array
    f_b_mps2: Array
    w_ib_b_radps: Array
    w_dot_ib_b_radps2: Array
    dtheta_b_rad: Array
    dv_b_mps: Array
    dw_ib_b_radps: Array
    ww_ib_b_rad2ps: Array
    cg_structural_m: Array
    airspeed_kcas: Array
    gs_mps: Array
    alpha_rad: Array
    throttle: Array
    dist_to_ltp_m: Array
    h_above_ltp_m: Array
    vert_dev_m: Array
    xtrack_dev_m: Array
    on_ground: NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def n_samples(self) -> int:
        """Number of samples ``T``."""
        return len(self)

    def slice(self, i0: int, i1: int) -> TruthBlock:
        """Samples ``i0 … i1 - 1`` as a block of the same type (views, no copies)."""
        # every field (the instance's __dict__) sliced into a new instance: the frozen
        # dataclass's __init__ would set the fields one by one again (the loop slices per epoch)
        out = object.__new__(type(self))
        out.__dict__.update({name: v[i0:i1] for name, v in self.__dict__.items()})
        return out


@dataclass(frozen=True)
class Truth(TruthBlock):
    """The whole flight: ``T = duration_s · rate_hz + 1`` samples from ``t_s = 0``."""

    @property
    def rate_hz(self) -> float:
        """The sample rate (the IMU rate) [Hz]."""
        return float((len(self) - 1) / (self.t_s[-1] - self.t_s[0])) if len(self) > 1 else 0.0


def concat_blocks(blocks: Sequence[TruthBlock]) -> Truth:
    """Consecutive blocks -> one :class:`Truth`."""
    return Truth(
        **{f.name: np.concatenate([getattr(b, f.name) for b in blocks]) for f in fields(TruthBlock)}
    )


def truth_to_table(truth: TruthBlock) -> pd.DataFrame:
    """The truth as the contract's ``truth.parquet`` columns, then the extra columns."""
    cols: dict[str, NDArray] = {
        "t_s": truth.t_s,
        "lat_deg": np.degrees(truth.lat_rad),
        "lon_deg": np.degrees(truth.lon_rad),
        "h_m": truth.h_m,
    }
    for i, c in enumerate(("vn_mps", "ve_mps", "vd_mps")):
        cols[c] = truth.v_n_mps[:, i]
    cols["roll_deg"] = np.degrees(truth.euler_rad[:, 0])
    cols["pitch_deg"] = np.degrees(truth.euler_rad[:, 1])
    cols["yaw_deg"] = geo.heading_deg(truth.euler_rad[:, 2])
    for i, c in enumerate(("fx_mps2", "fy_mps2", "fz_mps2")):
        cols[c] = truth.f_b_mps2[:, i]
    for i, c in enumerate(("wx_radps", "wy_radps", "wz_radps")):
        cols[c] = truth.w_ib_b_radps[:, i]
    cols["lat_rad"], cols["lon_rad"] = truth.lat_rad, truth.lon_rad  # exact, for the round trip
    for name, names in _EXTRA.items():
        for i, c in enumerate(names):
            cols[c] = getattr(truth, name)[:, i]
    for name in _SCALARS:
        cols[name] = getattr(truth, name)
    cols["on_ground"] = truth.on_ground
    return pd.DataFrame(cols)


def truth_from_table(df: pd.DataFrame) -> Truth:
    """Inverse of :func:`truth_to_table` (positions exact: radians are kept in extra columns)."""

    def stack(names: Sequence[str], scale: float = 1.0) -> Array:
        return np.stack([df[c].to_numpy(np.float64) * scale for c in names], axis=-1)

    return Truth(
        t_s=df["t_s"].to_numpy(np.float64),
        lat_rad=df["lat_rad"].to_numpy(np.float64),
        lon_rad=df["lon_rad"].to_numpy(np.float64),
        h_m=df["h_m"].to_numpy(np.float64),
        v_n_mps=stack(("vn_mps", "ve_mps", "vd_mps")),
        euler_rad=stack(("roll_deg", "pitch_deg", "yaw_deg"), np.pi / 180.0),
        f_b_mps2=stack(("fx_mps2", "fy_mps2", "fz_mps2")),
        w_ib_b_radps=stack(("wx_radps", "wy_radps", "wz_radps")),
        **{name: stack(names) for name, names in _EXTRA.items()},
        **{name: df[name].to_numpy(np.float64) for name in _SCALARS},
        on_ground=df["on_ground"].to_numpy(bool),
    )


def truth_to_arrays(truth: TruthBlock) -> dict[str, NDArray]:
    """Field name -> array (for ``numpy.savez``)."""
    return {f.name: getattr(truth, f.name) for f in fields(truth)}


def truth_from_arrays(arrays: dict[str, NDArray]) -> Truth:
    """Inverse of :func:`truth_to_arrays`."""
    return Truth(**{f.name: np.asarray(arrays[f.name]) for f in fields(TruthBlock)})
