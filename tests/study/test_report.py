"""The report (issue 9): a small campaign (K = 1 and 3, outages 5 and 10 s, 20 runs) end to end
with every figure rendered and its self-contained HTML validated, a run directory's report, and
the errors of ``cosim report`` on directories that are neither.

The HTML is parsed with ``html.parser`` (tags balanced, one document) and every ``<img>`` must be
an embedded PNG that PIL decodes; headless Chromium also loads it when ``/usr/bin/chromium``
exists (it does not on this CI image).
"""

from __future__ import annotations

import base64
import html
import io
import json
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from PIL import Image

from cosim import cli
from cosim.errors import InputError
from cosim.scenario import load_scenario
from cosim.study import chunk
from cosim.study.campaign import run_campaign
from cosim.study.cells import ChunkTask
from cosim.study.report import report_command

SMALL = """
[scenario]
name = "report-small"
description = "test: 60 s of the EDVE approach, outages of 5 and 10 s at 25 s"
duration_s = 60.0
seed = 5

[[gbas.outages]]
start_s = 25.0
duration_s = 5.0

[campaign]
outage_durations_s = [5.0, 10.0]
free_inertial_s = 20.0
runs = 20
chunk_runs = 10
bootstrap_samples = 500

[[campaign.configurations]]
name = "single"
imu_count = 1

[[campaign.configurations]]
name = "orthogonal-3"
imu_count = 3
"""

VOID = {"meta", "img", "br", "hr", "link", "input"}


class Checker(HTMLParser):
    """Collects the images and checks that every element is closed in order."""

    def __init__(self) -> None:
        super().__init__()
        self.stack: list[str] = []
        self.images: list[dict[str, str]] = []
        self.tags: set[str] = set()
        self.doctype = False

    def handle_decl(self, decl: str) -> None:
        self.doctype = self.doctype or decl.lower() == "doctype html"

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.add(tag)
        if tag == "img":
            self.images.append({k: v or "" for k, v in attrs})
        if tag not in VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag: str) -> None:
        assert self.stack and self.stack[-1] == tag, f"</{tag}> closes <{self.stack[-1:]}>"
        self.stack.pop()


def validate_html(path: Path) -> Checker:
    """Parse the page, check its structure, decode every embedded image; returns the parser."""
    text = path.read_text(encoding="utf-8")
    c = Checker()
    c.feed(text)
    c.close()
    assert c.doctype and not c.stack and {"html", "head", "body", "title", "table"} <= c.tags
    assert 'src="report/' not in text and "file:" not in text  # nothing outside the page
    for img in c.images:
        assert img["src"].startswith("data:image/png;base64,") and img["alt"]
        png = Image.open(io.BytesIO(base64.b64decode(img["src"].split(",", 1)[1], validate=True)))
        png.verify()
        assert png.format == "PNG" and png.size[0] > 300 and png.size[1] > 200
    chromium = shutil.which("chromium") if Path("/usr/bin/chromium").exists() else None
    if chromium:
        res = subprocess.run(
            [chromium, "--headless", "--disable-gpu", "--no-sandbox", "--dump-dom", path.as_uri()],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert res.returncode == 0 and "<table>" in res.stdout
    return c


def strict_chunk(task: ChunkTask, truth) -> chunk.ChunkResult:
    """The real chunk under floating-point traps, in the worker process where it runs."""
    with np.errstate(all="raise"):
        return chunk.compute_chunk(task, truth)


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp("report")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("COSIM_CACHE_DIR", str(root / "cache"))
        path = root / "report-small.toml"
        path.write_text(SMALL, encoding="utf-8")
        out = root / "campaign"
        summary = run_campaign(load_scenario(path), out, workers=2, chunk_fn=strict_chunk)
        yield SimpleNamespace(root=root, scenario=path, out=out, summary=summary)


@pytest.mark.slow
def test_small_campaign_report_renders_every_figure(small):
    report = small.out / "report"
    expected = [
        "fig3-free-inertial.png",
        "fig4-error-vs-outage.png",
        "fig5-improvement.png",
        "fig6-pl-orthogonal-3.png",
        "fig7-pl-single.png",
        "profile.png",
        "stanford-orthogonal-3-lat.png",
        "stanford-orthogonal-3-vert.png",
        "stanford-single-lat.png",
        "stanford-single-vert.png",
    ]
    assert sorted(p.name for p in report.glob("*.png")) == sorted(expected)
    page = validate_html(report / "report.html")
    assert len(page.images) == len(expected)
    text = (report / "report.html").read_text(encoding="utf-8")
    for claim in small.summary["claims"]:
        assert html.escape(claim["claim"]) in text


@pytest.mark.slow
def test_small_campaign_summary_has_the_contract_keys(small):
    s = json.loads((small.out / "summary.json").read_text())
    assert set(s["cells"]) == {
        f"{c}.{k}"
        for c in ("single", "orthogonal-3")
        for k in ("sweep-5s", "sweep-10s", "free-inertial-20s")
    }
    for cell in s["cells"].values():
        assert {
            "imu_count",
            "err_h_rms_m",
            "err_v_rms_m",
            "err_v_max_m",
            "vpl_max_m",
            "lpl_max_m",
            "epochs",
            "mi_epochs",
            "hmi_epochs",
            "alert_epochs",
            "availability",
            "longest_bridged_outage_s",
        } <= set(cell)
        assert cell["runs"] == 20 and cell["epochs"] == 20 * 601
    assert set(s["improvement_factor"]) == {"5", "10"}
    assert s["verdict"].endswith(f"of {len(s['claims'])} claims of the paper reproduced")
    assert set(s["max_bridged_outage_s"]) == {"1", "3"}
    for claim in s["claims"]:
        assert {"claim", "paper", "measured", "ci95", "theory"} <= set(claim)
        lo, hi = claim["ci95"]
        assert lo <= claim["measured"] <= hi or claim["unit"] == "s"  # bootstrap of a max: discrete
    # more IMUs, smaller coasting error: K = 1 over K = 3 above 1 in both sweep cells (20 paired
    # runs; with IMU errors dominating a 10 s coast the ratio tends to √3)
    assert all(v > 1.0 for v in s["improvement_factor"].values())


@pytest.mark.slow
def test_report_command_redraws_a_campaign_and_cli_prints_json(small, capsys):
    (small.out / "report" / "fig5-improvement.png").unlink()
    summary, text = report_command(small.out)
    assert summary["kind"] == "campaign" and len(summary["figures"]) == 10
    assert (small.out / "report" / "fig5-improvement.png").is_file() and "report.html" in text
    assert cli.main(["report", str(small.out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["kind"] == "campaign"


@pytest.mark.slow
def test_run_directory_report(small):
    from cosim.run import run_command

    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("COSIM_CACHE_DIR", str(small.root / "cache"))
        run_dir = small.root / "run"
        run_command(str(small.scenario), out_dir=str(run_dir), runs=3, progress=False)
    summary, text = report_command(run_dir)
    assert summary["kind"] == "run"
    names = sorted(Path(p).name for p in summary["figures"])
    assert names == [
        "profile.png",
        "run-errors.png",
        "run-pl.png",
        "run-stanford.png",
        "run-tse-fte-nse.png",
    ]
    page = validate_html(run_dir / "report" / "report.html")
    assert len(page.images) == 5


def test_report_refuses_what_it_cannot_read(tmp_path):
    with pytest.raises(InputError, match="neither a campaign directory"):
        report_command(tmp_path)
    (tmp_path / "manifest.json").write_text("{}")
    with pytest.raises(InputError, match="has not finished"):
        report_command(tmp_path)
    assert cli.main(["report", str(tmp_path)]) == 2
