"""Boring tooling in CI: the tree is ruff-clean (lint and format) and mypy-clean, and it stands
alone (no citation of a document outside the repository), and no module grows past 500 lines."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_ruff_check_is_clean():
    out = subprocess.run(
        [sys.executable, "-m", "ruff", "check", "."],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stdout + out.stderr


def test_ruff_format_is_clean():
    out = subprocess.run(
        [sys.executable, "-m", "ruff", "format", "--check", "."],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stdout + out.stderr


@pytest.mark.slow
def test_mypy_is_clean():
    out = subprocess.run(
        [sys.executable, "-m", "mypy", "cosim"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stdout[-3000:]


def _sources() -> list[Path]:
    """The text files of the code, the tests and the shipped data (no caches)."""
    out = []
    for top in ("cosim", "tests", "scenarios", "aircraft", "examples"):
        for p in sorted((ROOT / top).rglob("*")):
            if p.suffix in (".py", ".toml", ".md") and "__pycache__" not in p.parts:
                out.append(p)
    return out


def test_the_repository_stands_alone():
    # code, tests and shipped data cite primary sources or the repository's own docs/, never a
    # document outside the repository (the project's design notes, style guide or issue tracker)
    outside = re.compile(
        r"\b(" + "|".join(("DOMAIN", "DESIGN", "STYLE")) + r")\.md\b|\b[Ii]ssue \d+"
    )
    cited = re.compile(r"docs/([\w.-]+\.md)")
    hits, missing = [], []
    for p in _sources():
        text = p.read_text(encoding="utf-8", errors="replace")
        rel = p.relative_to(ROOT)
        hits += [
            f"{rel}:{text[: m.start()].count(chr(10)) + 1}: {m.group(0)}"
            for m in outside.finditer(text)
        ]
        missing += [
            f"{rel}: docs/{m.group(1)}"
            for m in cited.finditer(text)
            if not (ROOT / "docs" / m.group(1)).is_file()
        ]
    assert not hits, "\n".join(hits)
    assert not missing, "\n".join(missing)


def test_no_module_is_over_500_lines():
    # a module longer than this holds more than one idea: split it along the idea (as sim.py
    # into series.py, scenario.py into scenario_sections.py, campaign.py into campaign_dir.py)
    long = {
        str(p.relative_to(ROOT)): n
        for p in sorted((ROOT / "cosim").rglob("*.py"))
        if (n := len(p.read_text(encoding="utf-8").splitlines())) > 500
    }
    assert not long, long
