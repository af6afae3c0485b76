"""What a `cosim run` process pays for before and after its runs (docs/performance.md)."""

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
