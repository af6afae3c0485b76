"""The public Python API (``import cosim``): scenarios with overrides, a run in memory or on disk,
its tables, plots and report, telemetry replay — and ``import cosim`` stays cheap."""

import json
import math
import subprocess
import sys

import pandas as pd
import pytest
from matplotlib.figure import Figure
from support.contract import CONFIG_KEYS, GBAS_COLUMNS, NAV_COLUMNS, TRUTH_COLUMNS

import cosim
from cosim.scenario import Scenario, default_scenario, load_scenario

# 60 s of the default approach with one 5 s outage at 30 s: short, and it coasts
SHORT = {"scenario.duration_s": 60.0, "gbas.outages": [{"start_s": 30.0, "duration_s": 5.0}]}
HEAVY = ("numpy", "pandas", "pydantic", "numba", "jsbsim", "matplotlib", "scipy", "pymavlink")


def test_import_cosim_loads_no_heavy_module():
    code = "import sys, cosim; print(sorted({m.split('.')[0] for m in sys.modules} & set(sys.argv[1:])))"
    out = subprocess.run(
        [sys.executable, "-c", code, *HEAVY], capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "[]"
    assert {"load_scenario", "run", "campaign", "replay", "RunResult", "CampaignResult"} <= set(
        cosim.__all__
    )
    assert all(hasattr(cosim, name) for name in cosim.__all__)


def test_load_scenario_takes_names_paths_and_overrides(tmp_path):
    assert cosim.load_scenario() == default_scenario()
    assert cosim.load_scenario("edve-rwy26-single-imu") == load_scenario("edve-rwy26-single-imu")
    nested = cosim.load_scenario("edve-rwy26", imu={"count": 1, "accel": {"gm_sigma_mg": 2.4}})
    dotted = cosim.load_scenario("edve-rwy26", **{"imu.count": 1, "imu.accel.gm_sigma_mg": 2.4})
    assert nested == dotted and isinstance(nested, Scenario)
    assert nested.imu.count == 1 and nested.imu.accel.gm_sigma_mg == 2.4
    assert nested.imu.accel.gm_tau_s == default_scenario().imu.accel.gm_tau_s  # merged, not reset
    # a list replaces the list: one outage at 120 s instead of the default's at 200 s
    sc = cosim.load_scenario(**{"gbas.outages": [{"start_s": 120.0, "duration_s": 15.0}]})
    assert [(o.start_s, o.duration_s) for o in sc.gbas.outages] == [(120.0, 15.0)]
    assert cosim.load_scenario(sc, **{"imu.count": 1}).gbas.outages == sc.gbas.outages
    path = tmp_path / "mine.toml"
    path.write_text("[imu]\ncount = 1\n")
    assert cosim.load_scenario(path, **{"scenario.seed": 7}).scenario.seed == 7


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"imu.cuont": 1}, "unknown key 'imu.cuont'; did you mean 'count'?"),
        ({"imu.count": 0}, "imu.count = 0"),
        ({"imu.count.x": 1}, "'imu.count.x': imu.count is a value, not a table"),
        ({"imu": {"count": {"x": 1}}}, "imu.count"),
        ({"nosuch": {"a": 1}}, "unknown key 'nosuch'"),
    ],
)
def test_bad_overrides_are_named(overrides, message):
    with pytest.raises(cosim.InputError, match="overrides") as err:
        cosim.load_scenario("edve-rwy26", **overrides)
    assert message in str(err.value)


@pytest.fixture(scope="module")
def short_runs(tmp_path_factory):
    """The short scenario, 3 runs: once in memory (in an empty working directory), once on disk."""
    root = tmp_path_factory.mktemp("api")
    sc = cosim.load_scenario(**SHORT)
    cwd = root / "cwd"
    cwd.mkdir()
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(cwd)
        in_memory = cosim.run(sc, runs=3, progress=False)
    on_disk = cosim.run(sc, runs=3, out=root / "run", progress=False)
    return in_memory, on_disk, cwd


@pytest.mark.slow
def test_run_in_memory_writes_nothing_and_has_the_documented_tables(short_runs):
    result, _, cwd = short_runs
    assert list(cwd.iterdir()) == [] and result.out is None
    assert list(result.truth.columns[: len(TRUTH_COLUMNS)]) == TRUTH_COLUMNS
    assert list(result.gbas.columns[: len(GBAS_COLUMNS)]) == GBAS_COLUMNS
    assert list(result.nav.columns[: len(NAV_COLUMNS)]) == NAV_COLUMNS
    assert sorted(result.nav["run"].unique()) == [0, 1, 2] == list(result.runs["run"])
    assert len(result.nav) == 3 * 601  # 60 s at 10 Hz, both ends, per run
    (cfg,) = result.summary["configs"].values()
    assert CONFIG_KEYS <= cfg.keys() and cfg["imu_count"] == 3
    assert result.verdict == result.summary["verdict"] and result.integrity_kept
    coasting = result.nav[~result.nav["gbas_available"]]
    assert coasting["t_s"].min() == pytest.approx(30.0) and coasting["t_s"].max() == pytest.approx(
        34.9
    )
    assert "cosim run: edve-rwy26, 3 run(s)" in str(result)


@pytest.mark.slow
def test_run_on_disk_is_the_same_run_as_in_memory(short_runs):
    in_memory, on_disk, _ = short_runs
    d = on_disk.out
    assert json.loads((d / "summary.json").read_text()) == on_disk.summary
    pd.testing.assert_frame_equal(pd.read_parquet(d / "nav.parquet"), on_disk.nav)
    pd.testing.assert_frame_equal(pd.read_parquet(d / "truth.parquet"), on_disk.truth)
    pd.testing.assert_frame_equal(pd.read_parquet(d / "runs.parquet"), on_disk.runs)
    pd.testing.assert_frame_equal(on_disk.nav, in_memory.nav)  # determinism: same seed, same run
    drop = lambda s: {k: v for k, v in s.items() if k != "wall_s"}  # noqa: E731
    assert drop(on_disk.summary) == drop(in_memory.summary)


@pytest.mark.slow
def test_seed_changes_the_sensors_not_the_flight(short_runs):
    in_memory, _, _ = short_runs
    other = cosim.run(cosim.load_scenario(**SHORT), runs=3, seed=11, progress=False)
    assert other.scenario.scenario.seed == 11
    pd.testing.assert_frame_equal(other.truth, in_memory.truth)
    assert not other.nav["err_d_m"].equals(in_memory.nav["err_d_m"])


@pytest.mark.slow
def test_plot_and_report_from_memory(short_runs, tmp_path):
    result, on_disk, _ = short_runs
    fig = result.plot()
    assert isinstance(fig, Figure) and len(fig.axes) == 3  # N, E, D
    assert len(result.plot("protection").axes) == 2  # vertical, lateral
    with pytest.raises(ValueError, match="kind = 'nope'"):
        result.plot("nope")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="out=None"):
        result.report()
    html = result.report(tmp_path / "rep")
    assert html == tmp_path / "rep" / "report.html" and html.is_file()
    assert {"run-errors.png", "run-pl.png", "run-stanford.png", "profile.png"} <= {
        p.name for p in html.parent.glob("*.png")
    }
    assert on_disk.report() == on_disk.out / "report" / "report.html"


@pytest.mark.slow
def test_replay_sends_a_run_telemetry(short_runs):
    _, on_disk, _ = short_runs
    stats = cosim.replay(on_disk.out / "telemetry.tlog", to="udpout:127.0.0.1:9", speed=math.inf)
    assert stats.packets > 0 and stats.bad_packets == 0
    assert stats.duration_s == pytest.approx(60.0, abs=0.5)
    with pytest.raises(cosim.InputError):
        cosim.replay(on_disk.out / "telemetry.tlog", speed=0.0)


@pytest.mark.slow
def test_a_run_directory_costs_no_plotting(tmp_path):
    """``cosim run`` writes data only (figures come from ``cosim report``), so it never pays
    for importing matplotlib."""
    code = (
        "import sys, cosim; "
        f"cosim.run(cosim.load_scenario(**{SHORT!r}), out=sys.argv[1], progress=False); "
        "print(sorted({m.split('.')[0] for m in sys.modules} & {'matplotlib', 'PIL'}))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path / "run")], capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[]" and (tmp_path / "run" / "summary.json").is_file()
