"""What an IMU is: the per-axis error parameters of eq. (1)–(2), injected faults, and how the K
IMUs are mounted on the airframe.

Units: ``u`` is rad/s for a gyro and m/s² for an accelerometer. The scenario's deg/h, mg, ppm,
mrad are converted here (``from_config``) and nowhere else. Mounting DCMs ``C_sb (K, 3, 3)`` map
body to sensor frame k.
Reference: Groves, 2nd ed. (2013), ch. 4.4; Grosch, Belabbas & Meurer (2010) eq. (1)–(2).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from enum import Enum
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosim.geo import G0_MPS2, euler_to_dcm

if TYPE_CHECKING:
    from cosim.scenario import AccelErrors, GyroErrors, ImuConfig
    from cosim.scenario import ImuFault as ImuFaultConfig

Array = NDArray[np.float64]

DEG = math.pi / 180.0
TETRAHEDRON_AXES = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]]) / math.sqrt(3.0)


class Sensor(Enum):
    """The two sensor triads of an IMU."""

    GYRO = "gyro"
    ACCEL = "accel"


class FaultKind(Enum):
    """Scenario-declared sensor faults (``[[imu.faults]]``)."""

    STEP = "step"  # constant offset [u]
    RAMP = "ramp"  # offset growing at magnitude [u/s]
    STUCK = "stuck"  # output frozen at its last value
    NOISE = "noise"  # extra white noise, std magnitude [u] per sample


def _axes(x: ArrayLike) -> Array:
    """A parameter as a float64 array (``()`` for every axis alike, or ``(..., 3)``)."""
    return np.asarray(x, dtype=np.float64)


def _zero() -> Array:
    return np.zeros(())


def _inf() -> Array:
    return np.full((), math.inf)


@dataclass(frozen=True, eq=False)
class SensorErrorModel:
    """Per-axis error parameters of one sensor triad, SI (u = rad/s gyro, m/s² accel).

    Every parameter is a float64 array that broadcasts over the triad's axes ``(..., 3)``: shape
    ``()`` for a triad whose three axes are alike (every IMU of a scenario), ``(3,)`` per body
    axis or ``(R, 3)`` per run for the fused IMU of :func:`cosim.nav.fusion.fused_error_model`.
    Scalars given to the constructor are stored as 0-d arrays.

    Attributes
    ----------
    sensor : which triad.
    white_density_u_rthz : white-noise density N [u/√Hz]; per sample std N/√dt.
    gm_sigma_u : GM bias **stationary** std σ_b1 [u] (driving PSD 2σ²/τ).
    gm_tau_s : GM correlation time τ [s].
    bias_sigma_u : turn-on (constant) bias std [u].
    scale_factor_sigma : scale-factor error std [-].
    misalignment_sigma_rad : std of each off-diagonal of M [rad] (of its row: the sensed axis).
    quantum_u_s : increment quantum (LSB) [u·s = rad or m/s]; 0 = none. For a fused IMU the
        noise-equivalent quantum (its σ = q/√12 scales as the noise does).
    saturation_u : output range ±saturation [u]; inf = none.
    """

    sensor: Sensor
    white_density_u_rthz: Array
    gm_sigma_u: Array
    gm_tau_s: Array
    bias_sigma_u: Array = field(default_factory=_zero)
    scale_factor_sigma: Array = field(default_factory=_zero)
    misalignment_sigma_rad: Array = field(default_factory=_zero)
    quantum_u_s: Array = field(default_factory=_zero)
    saturation_u: Array = field(default_factory=_inf)

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name != "sensor":
                object.__setattr__(self, f.name, _axes(getattr(self, f.name)))
        for name, value in (
            ("white_density_u_rthz", self.white_density_u_rthz),
            ("gm_sigma_u", self.gm_sigma_u),
            ("bias_sigma_u", self.bias_sigma_u),
            ("scale_factor_sigma", self.scale_factor_sigma),
            ("misalignment_sigma_rad", self.misalignment_sigma_rad),
            ("quantum_u_s", self.quantum_u_s),
        ):
            if not np.all(np.isfinite(value) & (value >= 0.0)):
                raise ValueError(
                    f"{self.sensor.value} error model: {name} = {value!r}: must be ≥ 0"
                )
        if not np.all(np.isfinite(self.gm_tau_s) & (self.gm_tau_s > 0.0)):
            raise ValueError(
                f"{self.sensor.value} error model: gm_tau_s = {self.gm_tau_s!r}: "
                "must be a finite time > 0 s"
            )
        if not np.all(self.saturation_u > 0.0):
            raise ValueError(
                f"{self.sensor.value} error model: saturation_u = "
                f"{self.saturation_u!r}: must be > 0 (inf for none)"
            )

    @classmethod
    def from_gyro_config(cls, cfg: GyroErrors) -> SensorErrorModel:
        """From ``[imu.gyro]`` (deg/s/√Hz, deg/h, ppm, mrad, rad, deg/s)."""
        sat = cfg.saturation_dps
        return cls(
            Sensor.GYRO,
            _axes(cfg.noise_density_dps_rthz * DEG),
            _axes(cfg.gm_sigma_dph * DEG / 3600.0),
            _axes(cfg.gm_tau_s),
            _axes(cfg.bias_sigma_dph * DEG / 3600.0),
            _axes(cfg.scale_factor_sigma_ppm * 1e-6),
            _axes(cfg.misalignment_sigma_mrad * 1e-3),
            _axes(cfg.quantum_rad),
            _axes(math.inf if sat is None else sat * DEG),
        )

    @classmethod
    def from_accel_config(cls, cfg: AccelErrors) -> SensorErrorModel:
        """From ``[imu.accel]`` (mg/√Hz, mg, ppm, mrad, m/s, g)."""
        mg = 1e-3 * G0_MPS2
        sat = cfg.saturation_g
        return cls(
            Sensor.ACCEL,
            _axes(cfg.noise_density_mg_rthz * mg),
            _axes(cfg.gm_sigma_mg * mg),
            _axes(cfg.gm_tau_s),
            _axes(cfg.bias_sigma_mg * mg),
            _axes(cfg.scale_factor_sigma_ppm * 1e-6),
            _axes(cfg.misalignment_sigma_mrad * 1e-3),
            _axes(cfg.quantum_mps),
            _axes(math.inf if sat is None else sat * G0_MPS2),
        )


@dataclass(frozen=True, eq=False)
class ImuErrorModel:
    """The noise model of an IMU: its gyro and accelerometer triads (in that order).

    The one record that carries IMU errors between the stages: the sensors corrupt the truth
    with it (every IMU of an array alike), :func:`cosim.nav.fusion.fused_error_model` returns
    the fused IMU's model in the same type (per body axis, per run where the FDI excluded IMUs),
    and the navigator and the integrity monitor take their process noise from that.
    """

    gyro: SensorErrorModel
    accel: SensorErrorModel

    def __post_init__(self) -> None:
        if self.gyro.sensor is not Sensor.GYRO or self.accel.sensor is not Sensor.ACCEL:
            raise ValueError(
                "ImuErrorModel(gyro, accel): got "
                f"({self.gyro.sensor.value}, {self.accel.sensor.value})"
            )

    @classmethod
    def from_config(cls, imu: ImuConfig) -> ImuErrorModel:
        return cls(
            SensorErrorModel.from_gyro_config(imu.gyro),
            SensorErrorModel.from_accel_config(imu.accel),
        )


@dataclass(frozen=True)
class ImuFault:
    """One injected fault, SI: on axis ``axis`` (0..2) of ``sensor`` of IMU ``imu``.

    Active for ``start_s <= t_s < end_s``. ``magnitude_u`` is [u] (step), [u/s] (ramp), the
    std per sample [u] (noise), unused (stuck).
    """

    imu: int
    sensor: Sensor
    axis: int
    kind: FaultKind
    start_s: float
    end_s: float = math.inf
    magnitude_u: float = 0.0

    @classmethod
    def from_config(cls, f: ImuFaultConfig) -> ImuFault:
        """From one ``[[imu.faults]]`` entry (magnitude in deg/h or mg)."""
        sensor = Sensor(f.sensor)
        if sensor is Sensor.GYRO:
            mag = (f.magnitude_dph or 0.0) * DEG / 3600.0
        else:
            mag = (f.magnitude_mg or 0.0) * 1e-3 * G0_MPS2
        end = math.inf if f.duration_s is None else f.start_s + f.duration_s
        return cls(f.imu, sensor, "xyz".index(f.axis), FaultKind(f.kind), f.start_s, end, mag)


def check_mounting(C_sb: Array, tol: float = 1e-9) -> Array:
    """Validate mounting DCMs ``(K, 3, 3)`` (body -> sensor k): proper rotations, K >= 1."""
    C = np.asarray(C_sb, dtype=float)
    if C.ndim != 3 or C.shape[1:] != (3, 3) or C.shape[0] < 1:
        raise ValueError(f"IMU mounting: C_sb has shape {C.shape}; need (K, 3, 3) with K >= 1")
    err = np.abs(C @ np.swapaxes(C, 1, 2) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(C)
    bad = np.flatnonzero((err > tol) | (np.abs(det - 1.0) > tol) | ~np.isfinite(det))
    if bad.size:
        k = int(bad[0])
        raise ValueError(
            f"IMU mounting: C_sb[{k}] is not a rotation (|C Cᵀ - I| = {err[k]:.3g}, "
            f"det = {det[k]:.6g}); need an orthonormal matrix with det +1"
        )
    return C


def _axis_frame(x_b: Array) -> Array:
    """C_sb whose sensor x axis is ``x_b`` (unit, body) and z axis leans to body down."""
    z = np.array([0.0, 0.0, 1.0]) - x_b[2] * x_b
    z /= np.linalg.norm(z)
    return np.stack([x_b, np.cross(z, x_b), z])  # rows: sensor axes in body


def mounting_dcms(
    preset: str, count: int, euler_deg: Sequence[Sequence[float]] | None = None
) -> Array:
    """Mounting DCMs ``C_sb (K, 3, 3)`` of a preset.

    Parameters
    ----------
    preset : ``single`` (K = 1), ``aligned`` (K identical triads), ``orthogonal-3`` (the paper:
        3 aligned triads), ``tetrahedral`` (K <= 4 triads whose x axes point along the four
        tetrahedron directions ``[1,1,1], [1,−1,−1], [−1,1,−1], [−1,−1,1] / √3``, pairwise cos −1/3) or ``custom``.
    count : K.
    euler_deg : (K, 3) roll, pitch, yaw [deg] of sensor frame k relative to the body
        (``C_bs = euler_to_dcm(...)``, ``C_sb = C_bsᵀ``), for ``custom``.
    """
    if count < 1:
        raise ValueError(f"imu.count = {count}: need at least one IMU")
    want = {"single": 1, "orthogonal-3": 3}
    if preset in want and count != want[preset]:
        raise ValueError(
            f"imu.mounting = '{preset}' has {want[preset]} IMU(s), imu.count = {count}"
        )
    if preset in ("single", "aligned", "orthogonal-3"):
        return np.repeat(np.eye(3)[None], count, axis=0)
    if preset == "tetrahedral":
        if count > 4:
            raise ValueError(
                f"imu.mounting = 'tetrahedral' has at most 4 IMUs, imu.count = {count}"
            )
        return np.stack([_axis_frame(a) for a in TETRAHEDRON_AXES[:count]])
    if preset == "custom":
        e = np.asarray([] if euler_deg is None else euler_deg, dtype=float) * DEG
        if e.shape != (count, 3) or not np.isfinite(e).all():
            raise ValueError(f"imu.mounting_euler_deg: need {count} rows of 3 angles [deg]")
        return check_mounting(np.swapaxes(euler_to_dcm(e[:, 0], e[:, 1], e[:, 2]), 1, 2))
    raise ValueError(
        f"imu.mounting = '{preset}': allowed single, aligned, orthogonal-3, tetrahedral, custom"
    )
