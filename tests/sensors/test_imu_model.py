"""The IMU description: mounting presets and bad error-model or mounting input."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cosim.scenario import ImuConfig
from cosim.sensors.imu_model import (
    TETRAHEDRON_AXES,
    ImuErrorModel,
    check_mounting,
    mounting_dcms,
)

MODEL = ImuErrorModel.from_config(ImuConfig())


def test_mounting_presets_are_rotations() -> None:
    for preset, k in (("single", 1), ("aligned", 5), ("orthogonal-3", 3), ("tetrahedral", 4)):
        C = check_mounting(mounting_dcms(preset, k))
        assert C.shape == (k, 3, 3)
    tet = mounting_dcms("tetrahedral", 4)
    np.testing.assert_allclose(tet[:, 0, :], TETRAHEDRON_AXES)  # sensor x axes
    cos = tet[:, 0] @ tet[:, 0].T
    np.testing.assert_allclose(cos[~np.eye(4, dtype=bool)], -1 / 3)
    C = mounting_dcms("custom", 2, [(0, 0, 90), (180, 0, 0)])
    np.testing.assert_allclose(C[0] @ [1.0, 0, 0], [0, -1, 0], atol=1e-15)  # body x = sensor -y
    np.testing.assert_allclose(C[1], np.diag([1.0, -1, -1]), atol=1e-15)


@pytest.mark.parametrize(
    "bad",
    [
        lambda: mounting_dcms("aligned", 0),
        lambda: mounting_dcms("single", 3),
        lambda: mounting_dcms("tetrahedral", 5),
        lambda: mounting_dcms("custom", 2, [(0, 0, 0)]),
        lambda: check_mounting(np.diag([1.0, 1.0, 2.0])[None]),  # not orthonormal
        lambda: check_mounting(np.diag([1.0, 1.0, -1.0])[None]),  # a reflection
        lambda: check_mounting(np.zeros((0, 3, 3))),  # K = 0
        lambda: replace(MODEL.gyro, gm_sigma_u=-1.0),
        lambda: replace(MODEL.accel, gm_tau_s=-5.0),
        lambda: replace(MODEL.accel, gm_tau_s=0.0),
        lambda: replace(MODEL.gyro, white_density_u_rthz=float("nan")),
    ],
)
def test_bad_model_or_mounting_raises_value_error(bad) -> None:  # noqa: ANN001
    with pytest.raises(ValueError):
        bad()
