"""The README's Python example runs as written: every ``python`` block of its "Python API"
section, in order, in one namespace, in an empty working directory."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[2] / "README.md"


def python_blocks(section: str) -> list[str]:
    """The ``python`` code blocks of the README section titled ``section``."""
    text = README.read_text(encoding="utf-8")
    start = text.index(f"\n## {section}\n")
    end = text.find("\n## ", start + 1)
    return re.findall(r"```python\n(.*?)```", text[start : end if end > 0 else None], re.S)


@pytest.mark.slow
def test_the_readme_python_example_runs_as_written(tmp_path, monkeypatch, capsys):
    blocks = python_blocks("Python API")
    assert len(blocks) == 2
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, object] = {"__name__": "__main__"}
    for i, block in enumerate(blocks):
        exec(compile(block, f"README.md, Python API block {i + 1}", "exec"), namespace)
    printed = capsys.readouterr().out
    assert "K = 1: horizontal error in the outage up to" in printed and "K = 3:" in printed
    assert (tmp_path / "k3-report" / "report.html").is_file()
    assert (tmp_path / "paper-campaign" / "summary.json").is_file()
    assert "claims of the paper reproduced" in printed
    # in-memory runs wrote nothing else: only what the example asked for
    assert sorted(p.name for p in tmp_path.iterdir()) == ["k3-report", "paper-campaign"]
