"""What a `cosim run` process pays for before and after its runs (docs/performance.md)."""

import json
import os
import subprocess
import sys


def test_a_run_imports_no_scipy_stats(tmp_path):
    # the χ² and normal quantiles come from scipy.special (the same functions scipy.stats calls);
    # importing scipy.stats costs ~0.5 s (1-3 s on a loaded machine) of every run's start
    code = (
        "import sys, cosim; "
        "sc = cosim.load_scenario(**{'scenario.duration_s': 4.0, 'gbas.outages': [], "
        "'integrity.ins_monitor': True}); "
        "cosim.run(sc, out=sys.argv[1], progress=False); "
        "print('scipy.stats' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path / "run")], capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "False" and (tmp_path / "run" / "summary.json").is_file()


def test_the_run_command_imports_no_scipy_stats(tmp_path):
    # the command line's run (its SIGTERM handling lived beside the campaign, whose claims use
    # scipy.stats) imports what cosim.run does: python's import log names no scipy.stats module
    # (the package itself, loaded through scipy's __getattr__, is not in the log; its modules are)
    sc = tmp_path / "short.toml"
    sc.write_text("[scenario]\nduration_s = 4.0\n\n[gbas]\noutages = []\n")
    cmd = ["-X", "importtime", "-m", "cosim", "run", str(sc), "--no-progress"]
    out = subprocess.run(
        [sys.executable, *cmd, "--out", str(tmp_path / "run")], capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr[-2000:]
    imported = {line.rsplit("|", 1)[-1].strip() for line in out.stderr.splitlines()}
    assert "cosim.sim" in imported and "scipy.special" in imported
    assert not any(name.startswith("scipy.stats") for name in imported)


def _cosim(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    out = subprocess.run(
        [sys.executable, "-m", "cosim", *args], capture_output=True, text=True, env=env
    )
    assert out.returncode == 0, out.stderr[-2000:]
    return out


def test_warmup_fills_the_kernel_cache_that_a_first_run_then_only_loads(tmp_path):
    # `cosim warmup`, the end of an install, compiles every kernel a run uses into numba's cache
    # (an empty one here): a `cosim run` after it compiles nothing, for the default scenario and
    # for the one with the heading aid's update (numba's NUMBA_DEBUG_CACHE prints one "data saved"
    # per compiled signature, "data loaded" per cached one)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    truths = tmp_path / "truths"  # the warm-up flies its own short approach and caches no truth
    first = json.loads(
        _cosim("warmup", "--json", env={**env, "COSIM_CACHE_DIR": str(truths)}).stdout
    )
    assert first["compiled"] > 10 and first["loaded"] == 0
    assert not truths.exists() or not any(truths.iterdir())
    debug = {**env, "NUMBA_DEBUG_CACHE": "1"}
    for scenario in ("edve-rwy26", "edve-rwy26-heading-aid"):
        out = _cosim("run", scenario, "--no-progress", "--out", str(tmp_path / scenario), env=debug)
        assert "data loaded" in out.stdout and "data saved" not in out.stdout, scenario
    again = json.loads(_cosim("warmup", "--json", env=env).stdout)
    assert again["compiled"] == 0 and again["loaded"] > 0
