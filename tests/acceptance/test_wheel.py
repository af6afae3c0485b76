"""The built wheel, installed for real: the same experiments as the checkout, from anywhere.

The wheel is built from a copy of the checkout (its links as links, so setuptools has to follow
``cosim/scenarios -> ../scenarios``), installed *not* editable into a fresh virtual environment
that borrows the system's third-party packages (``--system-site-packages``: nothing is
downloaded), and run from a directory outside the checkout with no ``PYTHONPATH``.
"""

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
# what a checkout has that a wheel build must not see (nor write back into the checkout)
_NOT_SOURCE = shutil.ignore_patterns(
    ".git", "build", "dist", "*.egg-info", "__pycache__", ".*_cache", ".hypothesis", "runs", ".venv"
)


def _run(cmd: list[str], cwd: Path, env: dict[str, str], timeout: float = 600) -> str:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{' '.join(cmd)}\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    return proc.stdout


def _shipped(top: str) -> set[str]:
    """The files the package ships from the top-level directory ``top`` (wheel paths)."""
    root = ROOT / top
    return {f"cosim/{top}/{p.relative_to(root)}" for p in root.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """A venv with the wheel installed; (its bin directory, the environment to run it in)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(ROOT, src, symlinks=True, ignore=_NOT_SOURCE)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    pip_wheel = ["pip", "wheel", "--no-deps", "--no-build-isolation", "-w", str(tmp / "dist")]
    _run([sys.executable, "-m", *pip_wheel, str(src)], tmp, env)  # a path: "src" names a package
    (wheel,) = (tmp / "dist").glob("cosim-*.whl")
    venv = tmp / "venv"
    # no pip of its own: the system's pip, seen through the system site-packages, installs into
    # the interpreter that runs it (the venv's)
    _run(
        [sys.executable, "-m", "venv", "--system-site-packages", "--without-pip", str(venv)],
        tmp,
        env,
    )
    vpython = venv / "bin" / "python"
    _run(
        [str(vpython), "-m", "pip", "install", "--no-deps", "--no-build-isolation", str(wheel)],
        tmp,
        env,
    )
    elsewhere = tmp / "elsewhere"
    elsewhere.mkdir()
    return wheel, venv / "bin", env, elsewhere


@pytest.mark.slow
def test_the_wheel_carries_every_shipped_file(installed):
    wheel, *_ = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = _shipped("scenarios")
    if (ROOT / "aircraft").is_dir():
        shipped |= _shipped("aircraft")
    assert shipped and shipped <= names, sorted(shipped - names)
    assert "cosim/data/almanac-mops-24sat.yuma.txt" in names


@pytest.mark.slow
def test_installed_wheel_lists_and_runs_the_shipped_scenarios(installed, tmp_path):
    _, bindir, env, elsewhere = installed
    where = _run(
        [str(bindir / "python"), "-c", "import cosim; print(cosim.__file__)"], elsewhere, env
    )
    assert Path(where.strip()).is_relative_to(bindir.parent), where  # not the checkout's cosim

    listed = json.loads(_run([str(bindir / "cosim"), "scenarios", "--json"], elsewhere, env))
    names = [row["name"] for row in listed["scenarios"]]
    assert sorted(names) == sorted(p.stem for p in (ROOT / "scenarios").glob("*.toml"))
    assert names[0] == "edve-rwy26"

    run = ["run", "--json", "--no-progress", "--out"]
    checkout_env = {**env, "PYTHONPATH": str(ROOT)}
    checkout = subprocess.Popen(  # the editable install's run, beside the wheel's
        [sys.executable, "-m", "cosim", *run, str(tmp_path / "e")],
        cwd=ROOT,
        env=checkout_env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        from_wheel = json.loads(_run([str(bindir / "cosim"), *run, "w"], elsewhere, env))
        stdout, stderr = checkout.communicate(timeout=600)
    finally:
        checkout.kill()
    assert checkout.returncode == 0, stderr[-4000:]
    from_checkout = json.loads(stdout)
    assert (elsewhere / "w" / "summary.json").is_file()
    # the same experiment: every field but the wall time, bit for bit
    from_wheel.pop("wall_s"), from_checkout.pop("wall_s")
    assert from_wheel == from_checkout
    assert from_wheel["configs"]["K3-aligned"]["longest_bridged_outage_s"] == 10.0  # the outage
