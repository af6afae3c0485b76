"""The loop's contract (cosim.sim): the series and the flight it returns, one clock, run selection."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest

from cosim.runner import _fly_runs
from cosim.scenario import default_scenario
from cosim.sim import PER_RUN, Clock, Series, prepare_truth, simulate


@pytest.fixture(scope="module")
def short():
    sc = default_scenario().with_updates({"scenario": {"duration_s": 4.0}, "gbas": {"outages": []}})
    return sc, prepare_truth(sc)


def _equal(a: Series, b: Series) -> None:
    for f in fields(Series):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), f.name
        elif f.name == "gbas":  # shared by the runs: the same geometry
            assert np.array_equal(x.sigma_vert_m, y.sigma_vert_m), f.name
        elif isinstance(x, dict):  # levels_m: method -> (vpl, lpl), per run
            assert x.keys() == y.keys(), f.name
            for m in x:
                assert all(
                    np.array_equal(a, b, equal_nan=True) for a, b in zip(x[m], y[m], strict=True)
                ), m
        else:
            assert x == y, f.name


def test_take_and_concat_select_and_join_runs(short):
    sc, truth = short
    series, flown = simulate(sc, truth, np.arange(3))
    assert flown is truth  # open loop: the flight is the shared truth
    _equal(Series.concat([series.take([0]), series.take(slice(1, 3))]), series)
    alone, _ = simulate(sc, truth, np.array([2]))  # run 2 alone is run 2 of the batch
    _equal(alone, series.take([2]))
    # the run axis is where the fields say it is, and only there
    for f in fields(Series):
        value = getattr(series, f.name)
        if f.metadata == PER_RUN:
            assert value.shape[0] == 3, f.name
        elif f.name == "levels_m":
            assert all(a.shape[0] == 3 for pair in value.values() for a in pair)
        elif isinstance(value, np.ndarray):
            assert value.shape[0] == series.t_s.size, f.name
    with pytest.raises(ValueError, match="no parts"):
        Series.concat([])


def test_one_clock_for_the_monitor_the_series_and_the_truth(short):
    sc, truth = short
    clock = Clock.from_scenario(sc)
    series, _ = simulate(sc, truth, np.arange(1))
    assert np.array_equal(series.t_s, clock.epoch_t_s)
    assert np.array_equal(clock.epoch_t_s, truth.t_s[clock.epoch_samples])  # bit for bit
    assert np.array_equal(series.gbas.t_s, truth.t_s[clock.gbas_samples])


class _Recorder:
    def __init__(self) -> None:
        self.epochs: list = []

    def emit(self, epoch) -> None:  # noqa: ANN001
        self.epochs.append(epoch)


def test_telemetry_carries_the_chosen_run_of_the_batch_in_place(short):
    sc, truth = short
    rec = _Recorder()
    series, _ = _fly_runs(sc, truth, np.arange(3), 2, rec, False)
    assert len(rec.epochs) == series.t_s.size
    lat = np.array([ep.lat_rad for ep in rec.epochs])
    assert np.array_equal(lat, series.lat_rad[2])  # run 2, and the batch is not reordered
    assert np.array_equal(series.runs, np.arange(3))


@pytest.mark.parametrize("point", ["cg", "antenna"])
def test_alert_limits_at_the_estimate_are_those_of_the_deviations(point):
    # AlertLimits.at forms the distance to the LTP and the height above it from two rows of the
    # ECEF -> approach rotation; the reference: the estimated protected point (the antenna through
    # ned_to_lla) -> cosim.approach.deviations -> Annex 10 Tables B-68/B-69
    from types import SimpleNamespace

    from cosim import approach, geo
    from cosim.sim import AlertLimits

    sc = default_scenario().with_updates({"integrity": {"protected_point": point}})
    limits = AlertLimits.from_scenario(sc)
    fas = limits.fas
    d = np.array([30000.0, 9000.0, 5000.0, 2000.0, 800.0, 100.0, -300.0])  # far .. past the LTP
    rng = np.random.default_rng(5)
    lat, lon, h = approach.path_point(fas, d, rng.normal(0.0, 30.0, d.size))
    lat, lon, h = geo.ned_to_lla(rng.normal(0.0, 50.0, (d.size, 3)), lat, lon, h)  # off the path
    lever = rng.normal(0.0, 20.0, (d.size, 3))
    nav = SimpleNamespace(
        state=SimpleNamespace(lat_rad=lat, lon_rad=lon, h_m=h), antenna_lever_arm_n_m=lever
    )
    if point == "antenna":
        lat, lon, h = geo.ned_to_lla(lever, lat, lon, h)
    dev = approach.deviations(fas, lat, lon, h)
    val, lal = approach.cat1_alert_limits(fas, dev.dist_to_ltp_m, dev.h_above_ltp_m)
    got_val, got_lal = limits.at(nav)
    # the tables' slopes are < 0.1 m per m, the two routes agree to well below a micrometre
    np.testing.assert_allclose(got_val, val, rtol=0, atol=1e-7)
    np.testing.assert_allclose(got_lal, lal, rtol=0, atol=1e-7)
    assert np.ptp(val) > 10.0 and np.ptp(lal) > 10.0  # the points span the scaled parts


@pytest.mark.parametrize("run_epochs", [1, 14, 10**6])
def test_the_epoch_records_and_imu_samples_are_those_of_any_chunk_length(
    short, monkeypatch, run_epochs
):
    # the outputs formed per chunk of epochs (cosim.epochs) are those formed epoch by epoch (a
    # chunk of one, what a telemetry hook sees), for chunks that split the GBAS epochs anywhere;
    # the IMU samples drawn ahead over as many epochs, as those drawn epoch by epoch
    import cosim.epochs
    import cosim.sim

    sc, truth = short
    sc = sc.with_updates({"integrity": {"protected_point": "antenna"}})
    whole, _ = simulate(sc, truth, np.arange(2))
    monkeypatch.setattr(cosim.epochs, "CHUNK_RUN_EPOCHS", run_epochs)
    monkeypatch.setattr(cosim.sim._ImuAhead, "RUN_EPOCHS", run_epochs)
    assert cosim.epochs.chunk_epochs(2, 41) == min(41, max(1, run_epochs // 2))
    _equal(simulate(sc, truth, np.arange(2))[0], whole)


def test_the_first_fdi_alarm_is_the_first_epoch_that_alarmed():
    from types import SimpleNamespace

    from cosim.series import Recorder

    rec = Recorder(3, 5)
    for e, alarm in enumerate([[0, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 0], [1, 0, 0]]):
        rec.put_fdi(e, SimpleNamespace(isolated_imu=np.full(3, -1), alarm=np.array(alarm, bool)))
    t = 0.1 * np.arange(5)
    np.testing.assert_array_equal(rec.fdi_alarm_s(t), [t[2], t[1], np.nan])
