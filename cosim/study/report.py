"""``cosim report DIR``: the figures and the claims table of a campaign or a run directory.

A campaign directory (``manifest.json`` + ``campaign.parquet``) gets the paper's Fig. 3–7, a
Stanford diagram per configuration and the approach profile with the outages; a run directory
(``nav.parquet``, ``truth.parquet``, ``summary.json``) gets its errors with ±σ, its protection
levels against the alert limits, its Stanford diagram and its profile. Either way the figures
are PNG files in ``DIR/report/`` and ``DIR/report/report.html`` embeds them (base64), so the page
is one self-contained file that any browser opens.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from cosim import approach
from cosim.conventions import BASELINE
from cosim.errors import InputError
from cosim.io import read_table, write_text_atomic
from cosim.nav.scoring import plot_stanford, stanford_histogram
from cosim.scenario import Scenario, load_scenario
from cosim.study import figures
from cosim.study.cells import CellKind
from cosim.study.chunk import STANFORD_BINS, STANFORD_TOP

Figure = tuple[str, Path]  # (caption, PNG)

_CSS = """body{font-family:sans-serif;max-width:72em;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:.25em .6em;
text-align:right}th{background:#eee}td:first-child{text-align:left}img{max-width:100%}
figure{margin:2em 0}figcaption{font-style:italic}.yes{color:#060}.no{color:#a00}
.scroll{overflow-x:auto;max-width:100%}"""  # a table wider than the screen scrolls in its box


def _fmt(v: Any) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return "—" if not np.isfinite(v) else f"{v:.4g}"
    if isinstance(v, list):
        return "–".join(_fmt(x) for x in v)
    return str(v)


def _table(
    header: Sequence[str], rows: Sequence[Sequence[Any]], classes: Sequence[str] = ()
) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = []
    for i, row in enumerate(rows):
        cls = f' class="{classes[i]}"' if i < len(classes) and classes[i] else ""
        body.append(
            f"<tr{cls}>" + "".join(f"<td>{html.escape(_fmt(v))}</td>" for v in row) + "</tr>"
        )
    return f'<div class="scroll"><table><tr>{head}</tr>{"".join(body)}</table></div>'


def _img(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def write_html(path: Path, title: str, sections: Sequence[str], figs: Sequence[Figure]) -> Path:
    """One self-contained HTML page: the sections (HTML), then every figure embedded."""
    parts = [
        f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}'
        f"</title><style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>",
        *sections,
    ]
    for caption, png in figs:
        parts.append(
            f'<figure><img src="{_img(png)}" alt="{html.escape(caption)}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>"
        )
    parts.append("</body></html>")
    write_text_atomic(path, "\n".join(parts) + "\n")
    return path


# --- a campaign ------------------------------------------------------------------------------------


def _claims_html(claims: Sequence[dict[str, Any]]) -> str:
    rows = [
        [
            c["claim"],
            c["paper"],
            c["measured"],
            c["ci95"],
            c["theory"],
            c["unit"],
            c.get("mi_epochs"),
            c["agrees"],
        ]
        for c in claims
    ]
    cls = ["yes" if c["agrees"] else "no" for c in claims]
    return "<h2>Claims of the paper against cosim</h2>" + _table(
        ["claim", "paper", "cosim", "95 % CI", "theory", "unit", "MI epochs (coasting)", "agrees"],
        rows,
        cls,
    )


def _explanations_html(summary: dict[str, Any]) -> str:
    """The table "why the paper's number differs": one row per claim, one column per variant
    (measured value and 95 % interval), and the variant closest to the paper."""
    rows_in = summary.get("explanations") or []
    if not rows_in:
        return ""
    names = list(summary["variants"])
    header = ["claim", "paper", *names, "closest to the paper"]
    rows = []
    for r in rows_in:
        cells = []
        for v in names:
            x = r["values"].get(v)
            cells.append(
                "—"
                if x is None
                else f"{_fmt(x['measured'])} [{_fmt(x['ci95'])}]" + (" ✓" if x["agrees"] else "")
            )
        rows.append([r["claim"], r["paper"], *cells, r["closest"] or "—"])
    legend = "".join(
        f"<li><b>{html.escape(v)}</b>: {html.escape(t)}</li>"
        for v, t in summary["variants"].items()
    )
    return (
        "<h2>Why the paper's number differs</h2><p>Every claim measured under each variant of "
        "this campaign (the same runs, common random numbers; ✓: agrees with the paper). "
        f"Variants:</p><ul>{legend}</ul>" + _table(header, rows)
    )


def _heading_aid_html(df: pd.DataFrame) -> str:
    """Heading σ and the lateral PL with and without the heading aid, when the campaign ran the
    ``heading-aid`` counterfactual (or its baseline has the aid)."""
    need = {"variant", "sigma_heading_max_deg", "lpl_mean_m"}
    if not need <= set(df.columns) or df["variant"].nunique() < 2:
        return ""
    aid = df[df["heading_aid"]]["variant"].unique() if "heading_aid" in df.columns else []
    if len(aid) == 0:
        return ""
    g = df.groupby(["variant", "configuration", "kind", "outage_s"], sort=False).agg(
        sigma_heading_max_deg=("sigma_heading_max_deg", "mean"),
        lpl_mean_m=("lpl_mean_m", "mean"),
        lpl_max_m=("lpl_max_m", "mean"),
        heading_aid=("heading_aid", "first"),
    )
    rows = [[*k, *v] for k, v in zip(g.index, g.to_numpy().tolist(), strict=True)]
    return "<h2>Heading σ and lateral PL with and without the heading aid</h2>" + _table(
        [
            "variant",
            "configuration",
            "kind",
            "outage [s]",
            "max heading σ [deg] (run mean)",
            "mean LPL [m]",
            "max LPL [m] (run mean)",
            "heading aid",
        ],
        rows,
    )


def _cells_html(summary: dict[str, Any]) -> str:
    keys = [
        "imu_count",
        "outage_s",
        "runs",
        "err_h_rms_m",
        "err_v_rms_m",
        "coast_err_pos_max_mean_m",
        "vpl_max_m",
        "coast_vpl_max_mean_m",
        "coast_val_min_m",
        "bridged_vert_fraction",
        "bridged_fraction",
        "mi_epochs",
        "hmi_epochs",
        "availability",
    ]
    rows = [[cid, *(c.get(k) for k in keys)] for cid, c in summary["cells"].items()]
    f = summary.get("improvement_factor", {})
    ci = summary.get("improvement_factor_ci95", {})
    fr = summary.get("improvement_factor_mean_of_ratios", {})
    cir = summary.get("improvement_factor_mean_of_ratios_ci95", {})
    factor = _table(
        [
            "outage duration [s]",
            "ratio of mean errors K=1 / K=3",
            "95 % CI",
            "mean of per-run ratios",
            "95 % CI",
        ],
        [[k, v, ci.get(k), fr.get(k), cir.get(k)] for k, v in f.items()],
    )
    bridged = _table(
        ["IMUs", "longest bridged outage [s]"], list(summary["max_bridged_outage_s"].items())
    )
    return (
        "<h2>Improvement factor (maximum 3-D position error of an outage; paired bootstrap)</h2>"
        + factor
        + "<h2>Longest outage bridged with PL ≤ AL</h2>"
        + bridged
        + "<h2>Cells</h2>"
        + _table(["cell", *keys], rows)
    )


def _segments(df: pd.DataFrame) -> list[tuple[str, float, float]]:
    """One outage segment per outage cell (the first configuration's first run: cells share the
    outage schedule, and the first outage stands for the cell)."""
    first = df[df["configuration"] == df["configuration"].iloc[0]]
    seg = []
    for (kind, d), g in first.groupby(["kind", "outage_s"], sort=True):
        row = g.iloc[0]
        if np.isfinite(row["outage_start_s"]):
            label = f"{d:g} s" + (
                " (free inertial)" if kind == CellKind.FREE_INERTIAL.value else ""
            )
            seg.append((label, float(row["outage_start_s"]), float(row["outage_end_s"])))
    return sorted(seg, key=lambda s: s[2] - s[1])


def campaign_figures(directory: Path) -> list[Figure]:
    """Every figure of a campaign directory, drawn into ``directory/report/``."""
    d, out = Path(directory), Path(directory) / "report"
    df, curves = read_table(d / "campaign.parquet"), read_table(d / "curves.parquet")
    stanford = read_table(d / "stanford.parquet")
    # the figures are the campaign's own scenario; counterfactuals are in the tables
    df, curves, stanford = (_baseline(t) for t in (df, curves, stanford))
    summary = json.loads((d / "summary.json").read_text(encoding="utf-8"))
    figs: list[Figure] = []
    if (p := figures.fig3_free_inertial(df, curves, out / "fig3-free-inertial.png")) is not None:
        figs.append(
            ("Fig. 3 — free-inertial position error, and the improvement factor over time", p)
        )
    figs.append(
        (
            "Fig. 4 — position error against GBAS outage duration",
            figures.fig4_error_vs_duration(df, curves, out / "fig4-error-vs-outage.png"),
        )
    )
    if (p := figures.fig5_improvement(summary, out / "fig5-improvement.png")) is not None:
        figs.append(("Fig. 5 — improvement factor K = 1 / K = 3 against outage duration", p))
    named = {3: ("fig6", "Fig. 6"), 1: ("fig7", "Fig. 7")}
    for conf, k in figures._configs(df[df["kind"] == CellKind.SWEEP.value]):
        stem, label = named.pop(k, (f"fig-pl-{conf}", "Protection levels"))
        title = f"{label} — VPL of {conf} (K = {k}) through the outages against the VAL"
        figs.append(
            (
                title,
                figures.fig_protection_levels(
                    df, curves, conf, title, out / f"{stem}-pl-{conf}.png"
                ),
            )
        )
    for conf, _ in figures._configs(df):
        for axis in ("vert", "lat"):
            figs.append(
                (
                    f"Stanford diagram of {conf}, {axis}",
                    figures.fig_stanford(stanford, conf, axis, out / f"stanford-{conf}-{axis}.png"),
                )
            )
    sc = load_scenario(d / "scenario.toml")
    truth = read_table(d / "truth.parquet")
    figs.append(
        (
            "Approach profile with the outage segments",
            figures.fig_profile(
                truth, approach.Fas.from_config(sc.approach), _segments(df), out / "profile.png"
            ),
        )
    )
    return figs


def _baseline(t: pd.DataFrame) -> pd.DataFrame:
    return t if "variant" not in t.columns else t[t["variant"] == BASELINE]


def build_campaign_report(directory: Path) -> Path:
    """Draw a campaign's figures and write its ``report/report.html``; returns the HTML path."""
    d = Path(directory)
    summary = json.loads((d / "summary.json").read_text(encoding="utf-8"))
    if summary.get("study") == "threats":  # GBAS threats against the INS monitor
        from cosim.study.threat_report import threat_report

        return threat_report(d)
    figs = campaign_figures(d)
    df = read_table(d / "campaign.parquet")
    intro = (
        f"<p>Scenario <b>{html.escape(summary['scenario'])}</b> (hash "
        f"{html.escape(summary['scenario_hash'][:16])}…), {summary['runs']} runs per cell, "
        f"seed {summary['seed']}. Paper: Grosch, Belabbas &amp; Meurer, NAVITEC 2010.</p>"
        f"<p><b>{html.escape(summary.get('verdict', ''))}</b>.</p>"
    )
    if notes := summary.get("notes"):
        intro += "<ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in notes) + "</ul>"
    sections = [
        intro,
        _claims_html(summary["claims"]),
        _explanations_html(summary),
        _cells_html(summary),
        _heading_aid_html(df),
    ]
    return write_html(
        d / "report" / "report.html", f"cosim campaign — {summary['scenario']}", sections, figs
    )


# --- a run directory ---------------------------------------------------------------------------------


def _run_stanford(nav: pd.DataFrame, path: Path) -> Path:
    hist = stanford_histogram(
        nav["err_d_m"],
        nav["vpl_m"].where(np.isfinite(nav["vpl_m"]), np.inf),
        nav["val_m"],
        bins=STANFORD_BINS,
        max_value=STANFORD_TOP,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    return plot_stanford(hist, path, f"Stanford diagram, vertical, {hist.counts.sum()} epochs")


def _with_alert_limits(nav: pd.DataFrame, fas: approach.Fas) -> pd.DataFrame:
    """``nav`` with ``val_m, lal_m`` (computed from the estimated position when not stored)."""
    if "val_m" in nav and "lal_m" in nav:
        return nav
    dev = approach.deviations(
        fas,
        np.radians(nav["lat_deg"].to_numpy(float)),
        np.radians(nav["lon_deg"].to_numpy(float)),
        nav["h_m"].to_numpy(float),
    )
    val, lal = approach.cat1_alert_limits(fas, dev.dist_to_ltp_m, dev.h_above_ltp_m)
    return nav.assign(val_m=val, lal_m=lal)


def build_run_report(directory: Path) -> tuple[Path, list[Figure], dict[str, Any]]:
    """Draw a run directory's figures and write its ``report/report.html``."""
    d = Path(directory)
    summary = json.loads((d / "summary.json").read_text(encoding="utf-8"))
    html_path, figs = write_run_report(
        d / "report",
        summary,
        load_scenario(d / "scenario.toml"),
        read_table(d / "nav.parquet"),
        read_table(d / "truth.parquet"),
    )
    return html_path, figs, summary


def write_run_report(
    out: Path, summary: dict[str, Any], sc: Scenario, nav: pd.DataFrame, truth: pd.DataFrame
) -> tuple[Path, list[Figure]]:
    """A run's figures and ``report.html`` in ``out``, from its tables (a run directory's, or a
    :class:`cosim.RunResult`'s in memory); returns the HTML path and the figures."""
    fas = approach.Fas.from_config(sc.approach)
    nav = _with_alert_limits(nav, fas)
    spans = figures.run_spans(nav)
    figs: list[Figure] = [
        (
            "Navigation errors N, E, D with the ±σ of the filter",
            figures.fig_run_errors(nav, out / "run-errors.png"),
        ),
        (
            "Protection levels against the alert limits",
            figures.fig_run_protection(nav, out / "run-pl.png"),
        ),
        ("Stanford diagram (vertical, all runs)", _run_stanford(nav, out / "run-stanford.png")),
        (
            "Approach profile with the GBAS outages",
            figures.fig_profile(
                truth,
                fas,
                [(f"{t1 - t0:.1f} s", t0, t1) for t0, t1 in spans],
                out / "profile.png",
            ),
        ),
    ]
    if (p := figures.fig_run_path_errors(nav, out / "run-tse-fte-nse.png")) is not None:
        figs.append(("Total system error = flight technical error + navigation system error", p))
    keys = [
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
        "protected_point",
        "min_pl_error_ratio_vert",
        "min_pl_error_ratio_lat",
        "other_point_err_h_rms_m",
        "sigma_heading_max_deg",
    ]
    configs = summary.get("configs", {})
    rows = [[name, *(c.get(k) for k in keys)] for name, c in configs.items()]
    mkeys = ["mi_epochs", "hmi_epochs", "alert_epochs", "vpl_max_m"]
    mrows = [
        [name, m, *(v.get(k) for k in mkeys)]
        for name, c in configs.items()
        for m, v in c.get("by_method", {}).items()
    ]
    sections = [
        f"<p>Scenario <b>{html.escape(str(summary.get('scenario')))}</b>, "
        f"{summary.get('runs')} run(s). {html.escape(str(summary.get('verdict', '')))}</p>",
        "<h2>Summary</h2>" + _table(["configuration", *keys], rows),
        "<h2>Every protection-level method on the same runs</h2>"
        + _table(["configuration", "method", *mkeys], mrows),
    ]
    title = f"cosim run — {summary.get('scenario')}"
    return write_html(Path(out) / "report.html", title, sections, figs), figs


def report_command(directory: Path) -> tuple[dict[str, Any], str]:
    """``cosim report DIR``: the report of a campaign or a run directory; (summary, text)."""
    d = Path(directory)
    if (d / "manifest.json").is_file():
        try:
            status = json.loads((d / "manifest.json").read_text(encoding="utf-8")).get("status")
        except (OSError, ValueError, AttributeError):
            status = None
        if status != "complete":
            raise InputError(
                f"{d}: the campaign has not finished (manifest status {status!r}); run it again "
                "with --resume"
            )
    if (d / "campaign.parquet").is_file() and (d / "summary.json").is_file():
        html_path = build_campaign_report(d)
        summary = json.loads((d / "summary.json").read_text(encoding="utf-8"))
        pngs = sorted(str(p) for p in (d / "report").glob("*.png"))
        out = {
            "kind": "campaign",
            "directory": str(d),
            "html": str(html_path),
            "figures": pngs,
            "claims": summary["claims"],
        }
        lines = [f"campaign report: {html_path} ({len(pngs)} figures)"]
        lines += [
            f"  [{'agrees' if c['agrees'] else 'differs'}] {c['claim']}: paper {_fmt(c['paper'])}, "
            f"cosim {_fmt(c['measured'])} (95 % CI {_fmt(c['ci95'])})"
            for c in summary["claims"]
        ]
        return out, "\n".join(lines)
    if all(
        (d / f).is_file() for f in ("nav.parquet", "truth.parquet", "summary.json", "scenario.toml")
    ):
        html_path, figs, _ = build_run_report(d)
        out = {
            "kind": "run",
            "directory": str(d),
            "html": str(html_path),
            "figures": [str(p) for _, p in figs],
        }
        return out, f"run report: {html_path} ({len(figs)} figures)"
    if (d / "manifest.json").is_file():
        raise InputError(
            f"{d}: the campaign has not finished (no campaign.parquet); run it again with --resume"
        )
    raise InputError(
        f"{d}: neither a campaign directory (campaign.parquet, summary.json) nor a run directory "
        "(nav.parquet, truth.parquet, summary.json, scenario.toml)"
    )
