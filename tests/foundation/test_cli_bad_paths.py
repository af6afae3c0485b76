"""Every bad path of the command line ends in one clear line and exit status 2 (never a
traceback), loses nothing already written and leaves no hidden part file; run directories are
never shared or mixed."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cosim import cli, io
from cosim.io import directory_lock

SHORT = """
[scenario]
name = "short"
duration_s = 20.0

[[gbas.outages]]
start_s = 10.0
duration_s = 2.0

[campaign]
outage_durations_s = [2.0]
free_inertial_s = 0.0
runs = 2
bootstrap_samples = 100
"""


@pytest.fixture(scope="module")
def short(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("short") / "short.toml"
    path.write_text(SHORT, encoding="utf-8")
    return path


def _fails(capsys, argv: list[str], *expected: str) -> str:
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    for text in expected:
        assert text in err, err
    return err


def test_bad_output_paths_exit_2(short, tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("mine")
    run = ["run", str(short), "--no-progress", "--out"]
    _fails(capsys, [*run, str(afile / "sub")], f"--out {afile / 'sub'}", "a file is in the way")
    _fails(capsys, [*run, str(afile)], "exists and is not a directory")
    _fails(capsys, [*run, "/proc/x"], "--out /proc/x: cannot create the directory")
    campaign = ["campaign", str(short), "--no-progress", "--out"]
    _fails(capsys, [*campaign, str(afile)], f"--out {afile}: exists and is not a directory")
    _fails(capsys, [*campaign, "/proc/x"], "--out /proc/x: cannot create")
    density = ["density", "--T-s", "1", "--out"]
    _fails(capsys, [*density, str(afile / "sub")], "a file is in the way")
    _fails(capsys, [*density, "/proc/x"], "--out /proc/x: cannot create")
    assert afile.read_text() == "mine"


@pytest.fixture
def locked(tmp_path):
    """A directory this process cannot write into. Root writes through permission bits, so for
    root (CI's containers) the directory is made immutable (chattr +i, ext4/xfs/btrfs); where
    even that does not stop a write the test is skipped, naming why."""
    d = tmp_path / "locked"
    d.mkdir(mode=0o500)
    immutable = os.geteuid() == 0 and _chattr("+i", d)
    try:
        try:
            (d / "probe").touch()
        except OSError:
            yield d
        else:
            pytest.skip("no way to make a directory unwritable for root on this filesystem")
    finally:
        if immutable:
            _chattr("-i", d)


def _chattr(flag: str, path) -> bool:
    try:
        return subprocess.run(["chattr", flag, str(path)], capture_output=True).returncode == 0
    except OSError:  # no chattr
        return False


def test_an_unwritable_directory_exits_2(short, locked, capsys):
    for argv in (
        ["run", str(short), "--no-progress", "--out", str(locked / "r")],
        ["campaign", str(short), "--no-progress", "--out", str(locked)],
        ["density", "--T-s", "1", "--out", str(locked)],
    ):
        _fails(capsys, argv, str(locked))


def test_inputs_that_mean_nothing_are_refused(short, capsys):
    _fails(capsys, ["run", str(short), "--realtime"], "--realtime paces the live MAVLink stream")
    _fails(capsys, ["run", str(short), "--speed", "2"], "--speed paces the live MAVLink stream")
    _fails(capsys, ["density", "--T-s", "1e6"], "--T-s 1e+06: allowed 0 < T ≤ 600 s")
    _fails(capsys, ["density", "--T-s", "3600"], "allowed 0 < T ≤ 600 s")


def test_an_outage_by_height_above_the_start_is_refused(short, tmp_path, capsys):
    high = tmp_path / "high.toml"
    high.write_text(
        SHORT.replace("start_s = 10.0\nduration_s = 2.0", "at_height_m = 5000.0\nduration_s = 2.0")
    )
    _fails(
        capsys,
        ["run", str(high), "--no-progress", "--out", str(tmp_path / "h")],
        "at_height_m = 5000: beyond",
    )
    assert not (tmp_path / "h").exists()


def test_telemetry_run_out_of_range_names_its_source(short, tmp_path, capsys):
    bad = tmp_path / "tel.toml"
    bad.write_text(SHORT + "\n[telemetry]\nrun = 99\n", encoding="utf-8")
    out = tmp_path / "never"
    _fails(capsys, ["run", str(bad), "--out", str(out)], "telemetry.run = 99: only runs 0..0")
    err = _fails(capsys, ["run", str(short), "--telemetry-run", "3", "--runs", "2"])
    assert "--telemetry-run 3: only runs 0..1 exist" in err
    assert not out.exists()


def test_dask_options_exit_2_and_leave_no_running_campaign(short, tmp_path, capsys, monkeypatch):
    out = tmp_path / "dask"
    base = ["campaign", str(short), "--no-progress", "--executor", "dask", "--out", str(out)]
    _fails(capsys, [*base, "--scheduler", "notaurl"], "--scheduler notaurl: not a scheduler")
    assert not out.exists()
    monkeypatch.setitem(sys.modules, "distributed", None)  # as without the dist extra
    _fails(capsys, base, "pip install 'cosim[dist]'")
    monkeypatch.delitem(sys.modules, "distributed")
    from cosim.study import executors

    monkeypatch.setattr(executors, "SCHEDULER_TIMEOUT_S", 2)
    _fails(capsys, [*base, "--scheduler", "tcp://127.0.0.1:9"], "cannot reach the scheduler")
    assert json.loads((out / "manifest.json").read_text())["status"] == "failed"


def test_a_broken_pipe_is_not_a_traceback():
    cmd = f"{sys.executable} -m cosim scenarios | head -3"
    res = subprocess.run(["bash", "-c", f"set -o pipefail; {cmd}"], capture_output=True, text=True)
    assert len(res.stdout.splitlines()) == 3 and res.stderr == "", res.stderr


def test_runs_started_in_the_same_second_get_their_own_directories(tmp_path, monkeypatch):
    class Frozen:
        @staticmethod
        def now(tz):
            from datetime import datetime

            return datetime(2026, 12, 24, 11, 0, 0, tzinfo=tz)

    monkeypatch.setattr(io, "datetime", Frozen)
    a, b = (io.default_run_dir("x", tmp_path) for _ in range(2))
    assert a != b and a.is_dir() and b.is_dir() and b.name == f"{a.name}-2"


def test_a_run_directory_in_use_is_refused(short, tmp_path, capsys):
    out = tmp_path / "busy"
    with directory_lock(out, "cosim run"):
        _fails(capsys, ["run", str(short), "--out", str(out)], "another cosim run (pid ")
    assert not any(out.iterdir())


@pytest.mark.slow
def test_a_rerun_never_mixes_two_runs(short, tmp_path, monkeypatch):
    """A second run into the directory of a first: if it fails while flying, the first run is
    kept whole; once it writes, the first's files go (summary.json first), so a failure while
    writing leaves no summary.json claiming a complete run."""
    import cosim
    from cosim import runner

    out = tmp_path / "again"
    cosim.run(short, out=out, progress=False)
    first = {p.name: p.read_bytes() for p in out.iterdir()}

    def dies(*args, **kwargs):
        raise KeyboardInterrupt

    with monkeypatch.context() as mp:
        mp.setattr(runner, "_fly_runs", dies)
        with pytest.raises(KeyboardInterrupt):
            cosim.run(short, out=out, progress=False, seed=7)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == first
    import cosim.io

    written = cosim.io.write_parquet_atomic

    def fails_on_runs(path, df):
        if path.name == "runs.parquet":
            raise OSError("disk full")
        written(path, df)

    monkeypatch.setattr(cosim.io, "write_parquet_atomic", fails_on_runs)
    with pytest.raises(OSError, match="disk full"):
        cosim.run(short, out=out, progress=False, seed=7)
    names = {p.name for p in out.iterdir()}
    assert "summary.json" not in names and not any(n.startswith(".") for n in names)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupted_run_leaves_no_part_file(short, tmp_path, sig):
    out = tmp_path / f"stopped-{sig.name}"
    # the telemetry is paced at real time to a UDP port nobody reads, so the hidden tlog part
    # lives for the flight's 20 s: unpaced it lives well under a second at the run's end, and a
    # signal sent when it was seen could land after the run had finished (exit 0, seen under load)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    live = ["--mavlink", f"udpout:127.0.0.1:{port}", "--speed", "1"]
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cosim",
            "run",
            str(short),
            "--runs",
            "50",
            *live,
            "--out",
            str(out),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    t_end = time.monotonic() + 120
    while not (out / ".telemetry.tlog.part").exists():  # the run is under way
        assert proc.poll() is None and time.monotonic() < t_end, proc.stderr.read()
        time.sleep(0.05)
    os.killpg(proc.pid, sig)
    assert proc.wait(60) == 130
    assert proc.stderr.read().strip().endswith("cosim run: interrupted")
    assert not out.exists() or list(out.iterdir()) == []


def test_aircraft_are_those_cosim_flies_and_jsbsim_stays_off_stdout(tmp_path, capsys):
    from cosim.installation import shipped_aircraft

    bad = tmp_path / "bad.toml"
    bad.write_text('[aircraft]\nmodel = "A320"\n')
    listed = ", ".join(shipped_aircraft())
    assert listed == "737, DHC6, c310"  # the aircraft/ directory, not JSBSim's ~60 models
    _fails(capsys, ["run", str(bad)], f"not an aircraft of cosim; shipped: {listed}")
    # a JSBSim model that cannot fly the approach (the ball): one line, nothing on stdout
    ball = tmp_path / "ball"
    ball.mkdir()
    c310 = (Path(__file__).parents[2] / "aircraft" / "c310" / "installation.toml").read_text()
    (ball / "installation.toml").write_text(c310.replace('model = "c310"', 'model = "ball"'))
    sc = tmp_path / "ball.toml"
    sc.write_text(
        '[scenario]\nduration_s = 5.0\n[gbas]\noutages = []\n[aircraft]\nmodel = "./ball"\n'
    )
    res = subprocess.run(
        [sys.executable, "-m", "cosim", "run", str(sc), "--json", "--out", str(tmp_path / "r")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 2 and res.stdout == ""
    assert (
        res.stderr.startswith("cosim run: error: trim failed") and len(res.stderr.splitlines()) == 1
    )
