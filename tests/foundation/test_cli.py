"""The command line: exit statuses and messages, as a user sees them (subprocess)."""

import json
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


def _console(tmp_path, body: str, *argv: str) -> subprocess.CompletedProcess:
    """``cosim.cli.console`` as the process, after ``body`` ran in it."""
    code = "\n".join(
        ["import atexit, sys, threading, time", body, f"sys.argv = ['cosim', *{list(argv)!r}]"]
        + ["from cosim.cli import console", "console()"]
    )
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=120
    )


def test_the_console_skips_the_teardown_but_not_the_exit_handlers_or_the_output(tmp_path):
    # console() ends the process with os._exit after the command: the exit handlers have run,
    # the whole JSON is on stdout, and the status is the command's
    at_exit = "atexit.register(lambda: open('handler-ran', 'w').close())"
    ok = _console(tmp_path, at_exit, "scenarios", "--json")
    assert ok.returncode == 0 and (tmp_path / "handler-ran").is_file()
    assert "edve-rwy26" in {r["name"] for r in json.loads(ok.stdout)["scenarios"]}
    bad = _console(tmp_path, "", "run", str(tmp_path / "missing.toml"))
    assert bad.returncode == 2 and "no such scenario file" in bad.stderr


def test_the_console_lets_a_live_thread_finish(tmp_path):
    # another thread still alive (not a daemon) when the command returns: the process ends the
    # ordinary way, after the thread
    late = "\n".join(
        [
            "import cosim.cli",
            "command = cosim.cli.main",
            "def main():",
            "    status = command()",
            "    done = lambda: (time.sleep(0.3), open('thread-done', 'w').close())",
            "    threading.Thread(target=done).start()",
            "    return status",
            "cosim.cli.main = main",
        ]
    )
    out = _console(tmp_path, late, "scenarios")
    assert out.returncode == 0 and (tmp_path / "thread-done").is_file(), out.stderr


def test_the_console_skips_the_teardown_with_a_daemon_thread_alive(tmp_path):
    # a daemon thread alive when the command returns (tqdm's monitor, started by `cosim run`'s
    # progress bar, is one): the interpreter would not wait for it either, so the teardown is
    # still skipped (an object of __main__ is not finalized) and the exit handlers run
    body = "\n".join(
        [
            "import os",
            "fd = os.open('torn-down', os.O_CREAT | os.O_WRONLY)",
            "class Kept:",  # finalized in the teardown; its defaults outlive the module's names
            "    def __del__(self, write=os.write, fd=fd):",
            "        write(fd, b'torn down')",
            "kept = Kept()",
            "threading.Thread(target=time.sleep, args=(60,), daemon=True).start()",
            "atexit.register(lambda: open('handler-ran', 'w').close())",
        ]
    )
    out = _console(tmp_path, body, "scenarios")
    assert out.returncode == 0 and (tmp_path / "handler-ran").is_file(), out.stderr
    assert (tmp_path / "torn-down").read_bytes() == b""
