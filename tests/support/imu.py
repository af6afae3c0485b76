"""IMU test helpers: a static truth and error models with all but the named errors zero."""

import numpy as np

from cosim.sensors.imu_model import G0_MPS2 as G
from cosim.sensors.imu_model import ImuErrorModel, Sensor, SensorErrorModel


def static_truth(
    T: int, dt: float = 0.01, t0: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A level, non-rotating body: Δθ = 0, Δv = -g dt (z down), times of samples t0+1 … t0+T."""
    return (
        np.zeros((T, 3)),
        np.tile([0.0, 0.0, -G * dt], (T, 1)),
        dt * np.arange(t0 + 1, t0 + T + 1),
    )


def only(gyro: dict | None = None, accel: dict | None = None) -> ImuErrorModel:
    """A model with every error zero except the ones given."""
    zero = dict(white_density_u_rthz=0.0, gm_sigma_u=0.0, gm_tau_s=1.0)
    return ImuErrorModel(
        SensorErrorModel(Sensor.GYRO, **{**zero, **(gyro or {})}),
        SensorErrorModel(Sensor.ACCEL, **{**zero, **(accel or {})}),
    )
