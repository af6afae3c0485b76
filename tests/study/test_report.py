"""The report: a small campaign (K = 1 and 3, outages 5 and 10 s, 20 runs) end to end
with every figure rendered and its self-contained HTML validated, a run directory's report, and
the errors of ``cosim report`` on directories that are neither.

The HTML is parsed with ``html.parser`` (tags balanced, one document) and every ``<img>`` must be
an embedded PNG that PIL decodes. Then headless Chromium opens the run's and the campaign's page
at 1366 × 900 (a laptop): every image loaded, no console error, no table wider than the screen
unless it scrolls in its own box, and a screenshot that is not blank (``support.browser``; in CI
a missing Chromium fails these tests).
"""

from __future__ import annotations

import base64
import html
import io
import json
from html.parser import HTMLParser
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from PIL import Image
from support.browser import HEIGHT_PX, WIDTH_PX, PageReport, inspect_page

import cosim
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
    return c


def check_in_browser(page: Path, tmp_path: Path, min_images: int) -> PageReport:
    """Open the page in headless Chromium; assert a reader on a laptop meets no problem."""
    seen = inspect_page(page)
    assert seen.problems() == [], seen.problems()
    assert len(seen.measure["images"]) >= min_images and seen.measure["tables"]
    shot = Image.open(io.BytesIO(seen.screenshot_png))
    (tmp_path / f"{page.parent.parent.name}.png").write_bytes(seen.screenshot_png)
    assert shot.size == (WIDTH_PX, HEIGHT_PX)
    grey = np.asarray(shot.convert("L"), dtype=float)
    assert grey.std() > 10.0  # text, tables and a figure, not a blank page
    return seen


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
def test_campaign_result_is_the_directory_as_tables(small):
    result = cosim.CampaignResult.from_directory(small.out)
    assert list(result.cells.index) == list(small.summary["cells"])
    assert (result.cells["runs"] == 20).all() and result.cells.index.name == "cell"
    assert list(result.claims["claim"]) == [c["claim"] for c in small.summary["claims"]]
    assert {"paper", "measured", "ci95", "agrees"} <= set(result.claims.columns)
    assert len(result.runs) == 20 * len(result.cells)  # campaign.parquet: run × cell
    assert len(result.figures) == 10 and result.report_html == small.out / "report" / "report.html"
    assert result.verdict == small.summary["verdict"] and "improvement factor" in str(result)


@pytest.fixture(scope="module")
def run_dir(small):
    """A 3-run run directory of the small scenario, with its report drawn."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("COSIM_CACHE_DIR", str(small.root / "cache"))
        out = small.root / "run"
        cosim.run(small.scenario, runs=3, out=out, progress=False)
    summary, _ = report_command(out)
    return SimpleNamespace(out=out, summary=summary)


@pytest.mark.slow
def test_run_directory_report(run_dir):
    assert run_dir.summary["kind"] == "run"
    names = sorted(Path(p).name for p in run_dir.summary["figures"])
    assert names == [
        "profile.png",
        "run-errors.png",
        "run-pl.png",
        "run-stanford.png",
        "run-tse-fte-nse.png",
    ]
    page = validate_html(run_dir.out / "report" / "report.html")
    assert len(page.images) == 5


@pytest.mark.slow
def test_run_report_reads_on_a_laptop_in_a_real_browser(run_dir, tmp_path):
    seen = check_in_browser(run_dir.out / "report" / "report.html", tmp_path, min_images=5)
    assert seen.measure["title"].startswith("cosim run")


@pytest.mark.slow
def test_campaign_report_reads_on_a_laptop_in_a_real_browser(small, tmp_path):
    seen = check_in_browser(small.out / "report" / "report.html", tmp_path, min_images=10)
    # the cells table is wider than the page: it scrolls inside its box, the page does not
    widest = max(seen.measure["tables"], key=lambda t: t["width"])
    assert widest["scroller_scroll_width"] > widest["scroller_client_width"]


def test_the_browser_check_sees_what_a_reader_would(tmp_path):
    """The checks can fail: a broken image, a console error, an exception, an overflowing
    table are each reported (and a sound page is not)."""
    bad = tmp_path / "bad.html"
    bad.write_text(
        '<!DOCTYPE html><html><head><title>bad</title></head><body><img alt="broken" '
        'src="data:image/png;base64,AAAA"><table><tr><td style="min-width:3000px">wide</td>'
        '</tr></table><script>console.error("drawn wrong"); undefinedFunction();</script>'
        "</body></html>",
        encoding="utf-8",
    )
    problems = inspect_page(bad).problems()
    assert any("image not loaded: 'broken'" in p for p in problems), problems
    assert any("console.error: drawn wrong" in p for p in problems), problems
    assert any("uncaught" in p and "undefinedFunction" in p for p in problems), problems
    assert any("table 0" in p and "overflows" in p for p in problems), problems
    assert any("scrolls sideways" in p for p in problems), problems
    good = tmp_path / "good.html"
    good.write_text(
        '<!DOCTYPE html><html><head><title>good</title></head><body><div style="overflow-x:auto">'
        '<table><tr><td style="min-width:3000px">wide</td></tr></table></div></body></html>',
        encoding="utf-8",
    )
    assert inspect_page(good).problems() == []


def test_report_refuses_what_it_cannot_read(tmp_path):
    with pytest.raises(InputError, match="neither a campaign directory"):
        report_command(tmp_path)
    (tmp_path / "manifest.json").write_text("{}")
    with pytest.raises(InputError, match="has not finished"):
        report_command(tmp_path)
    assert cli.main(["report", str(tmp_path)]) == 2
