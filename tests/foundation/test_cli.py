"""The command line: exit statuses and messages, as a user sees them (subprocess)."""

import subprocess
import sys

import pytest


def cosim(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "cosim", *args], capture_output=True, text=True, timeout=120
    )


def test_version_and_scenarios():
    assert cosim("--version").stdout.startswith("cosim ")
    out = cosim("scenarios")
    assert out.returncode == 0 and "edve-rwy26" in out.stdout
    rows = {line.split()[0]: line.split()[1] for line in out.stdout.splitlines() if line.strip()}
    for name, aircraft in (
        ("edve-rwy26", "737"),
        ("edve-rwy26-dhc6", "DHC6"),
        ("edve-rwy26-c310", "c310"),
    ):
        assert rows[name] == aircraft  # each aircraft's scenario, and the aircraft it flies


@pytest.mark.parametrize(
    "command", ["run", "campaign", "replay", "report", "density", "scenarios", "warmup", "bench"]
)
def test_every_command_documents_its_options(command):
    out = cosim(command, "--help")
    assert out.returncode == 0 and "--json" in out.stdout


def test_run_help_lists_the_design_options():
    text = cosim("run", "--help").stdout
    for opt in ("--out", "--runs", "--seed", "--mavlink", "--realtime"):
        assert opt in text


def test_bad_scenario_exits_2_without_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[gbas]\ngad = 'Z'\n")
    out = cosim("run", str(bad), "--out", str(tmp_path / "run"))
    assert out.returncode == 2
    assert "gbas.gad = 'Z'" in out.stderr and "Traceback" not in out.stderr
    assert not (tmp_path / "run").exists()  # nothing written for a scenario that did not load
    missing = cosim("run", str(tmp_path / "missing.toml"))
    assert missing.returncode == 2 and "no such scenario file" in missing.stderr


def test_bad_option_exits_2():
    out = cosim("run", "--runs", "0")
    assert out.returncode == 2 and "must be ≥ 1" in out.stderr
