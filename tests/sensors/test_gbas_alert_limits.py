"""`[integrity] alert_limits`: CAT I scaled limits by default, fixed limits when asked."""

import numpy as np

from cosim import approach
from cosim.scenario import Scenario
from cosim.sensors.gbas import GbasEmulator


def _geometry(sc: Scenario):
    fas = approach.Fas.from_config(sc.approach)
    d = np.array([20000.0, 5000.0, 500.0])
    lat, lon, h = approach.path_point(fas, d)
    return GbasEmulator.from_scenario(sc).geometry(np.arange(3.0), lat, lon, h, np.zeros((3, 3)))


def test_default_limits_scale_with_height_and_distance():
    g = _geometry(Scenario())
    assert g.val_m[0] == 43.35 and g.lal_m[0] == 69.15  # above 1340 ft, beyond 7.5 km
    assert g.val_m[2] == 10.0 and g.lal_m[2] == 40.0  # below 200 ft, within 873 m


def test_fixed_limits_apply_everywhere_and_gate_availability():
    sc = Scenario().with_updates(
        {"integrity": {"alert_limits": "fixed", "val_m": 2.0, "lal_m": 40.0}}
    )
    g = _geometry(sc)
    assert np.all(g.val_m == 2.0) and np.all(g.lal_m == 40.0)
    # a 2 m VAL is below any VPL of the nominal constellation: no fix is available
    assert np.all(g.vpl_m > 2.0) and not g.available.any()
