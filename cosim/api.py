"""The public Python API: what ``import cosim`` offers scripts and notebooks (and the CLI calls).

>>> import cosim
>>> sc = cosim.load_scenario("edve-rwy26", **{"imu.count": 1})   # doctest: +SKIP
>>> result = cosim.run(sc, runs=10)                              # doctest: +SKIP
>>> result.nav.groupby("run")["err_d_m"].abs().max()             # doctest: +SKIP

Every heavy module (numpy, pandas, pydantic, numba, JSBSim, matplotlib) is imported inside the
functions, so ``import cosim`` costs only this file.
"""

from __future__ import annotations

import contextlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.figure import Figure

    from cosim.scenario import Scenario
    from cosim.telemetry.replay import ReplayStats

PlotKind = Literal["errors", "protection", "path-errors"]


# --- scenarios ------------------------------------------------------------------------------------


def _merge(
    into: dict[str, Any], updates: Mapping[str, Any], source: str, prefix: tuple[str, ...] = ()
) -> None:
    """Merge ``updates`` into ``into`` in place: tables key by key, anything else replaced."""
    from cosim.errors import InputError

    for key, value in updates.items():
        *parents, last = key.split(".")
        node = into
        for i, part in enumerate(parents):
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                name = ".".join((*prefix, *parents[: i + 1]))
                full = ".".join((*prefix, key))
                raise InputError(f"{source}: '{full}': {name} is a value, not a table")
            node = child
        if isinstance(value, Mapping) and isinstance(node.get(last), dict):
            _merge(node[last], value, source, (*prefix, *parents, last))
        else:
            node[last] = dict(value) if isinstance(value, Mapping) else value


def with_overrides(sc: Scenario, overrides: Mapping[str, Any]) -> Scenario:
    """``sc`` with ``overrides`` merged in and validated again.

    Parameters
    ----------
    sc : a scenario.
    overrides : nested tables (``{"imu": {"count": 1}}``), dotted keys (``{"imu.count": 1}``) or
        both; a table is merged key by key, a value or a list (``"gbas.outages": [...]``) replaces
        what was there.

    Raises
    ------
    InputError : an unknown key or a bad value, named as a scenario file's would be.
    """
    from cosim.scenario import validate_scenario

    data = sc.model_dump()
    source = f"{sc.scenario.name} (overrides {', '.join(overrides)})"
    _merge(data, overrides, source)
    return validate_scenario(data, source)


def load_scenario(
    name_or_path: Scenario | str | Path | None = None, /, **overrides: Any
) -> Scenario:
    """A shipped scenario by name, or a scenario file, with overrides; the frozen ``Scenario``.

    Parameters
    ----------
    name_or_path : ``"edve-rwy26-single-imu"`` (see ``cosim scenarios``), a path to a TOML
        file, None for the default EDVE runway 26 scenario, or a ``Scenario`` to override.
    **overrides : scenario sections as nested tables (``imu={"count": 1}``) or dotted keys
        (``**{"imu.count": 1, "gbas.outages": [{"start_s": 120.0, "duration_s": 15.0}]}``).

    Returns
    -------
    Scenario : validated and frozen; ``Scenario.model_dump()`` gives its tables.

    Raises
    ------
    InputError : no such scenario, or a bad key or value (one line naming file, field and what
        is allowed).
    """
    from cosim import scenario as scn

    if name_or_path is None:
        sc = scn.default_scenario()
    elif isinstance(name_or_path, scn.Scenario):
        sc = name_or_path
    else:
        sc = scn.load_scenario(name_or_path)
    return with_overrides(sc, overrides) if overrides else sc


# --- one scenario -------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunResult:
    """One scenario flown, sensed, navigated and monitored: the run directory, in memory.

    Attributes
    ----------
    scenario : the fully resolved scenario that ran.
    summary : what ``summary.json`` holds (``{"scenario", "runs", "wall_s", "verdict",
        "verdict_class", "integrity_kept", "available", "configs": {NAME: {...}}}``).
    truth : ``truth.parquet``: ``t_s, lat_deg, lon_deg, h_m, vn_mps, ve_mps, vd_mps, roll_deg,
        pitch_deg, yaw_deg, fx_mps2, fy_mps2, fz_mps2, wx_radps, wy_radps, wz_radps`` (the flight
        of run 0 or of the telemetry run in closed loop).
    gbas : ``gbas.parquet``: ``run, t_s, available, n_sats, lat_deg, …, vpl_m, lpl_m``.
    nav : ``nav.parquet``: ``run, t_s, lat_deg, …, err_n_m, err_e_m, err_d_m, sigma_n_m, …,
        gbas_available, vpl_m, lpl_m, vpl_alert, lpl_alert`` (+ ``val_m, lal_m`` and more).
    runs : ``runs.parquet``: one row of statistics per Monte-Carlo run.
    out : the run directory written, or None (``cosim.run(..., out=None)`` writes nothing).
    """

    scenario: Scenario
    summary: dict[str, Any]
    truth: pd.DataFrame = field(repr=False)
    _gbas: pd.DataFrame | None = field(repr=False)  # None: in out/gbas.parquet
    _nav: pd.DataFrame | None = field(repr=False)
    runs: pd.DataFrame = field(repr=False)
    out: Path | None = None

    @cached_property
    def gbas(self) -> pd.DataFrame:
        """``gbas.parquet`` (read from the run directory on first use, if the run wrote one)."""
        return self._table(self._gbas, "gbas")

    @cached_property
    def nav(self) -> pd.DataFrame:
        """``nav.parquet`` (read from the run directory on first use, if the run wrote one:
        the run streamed it there chunk by chunk and did not keep it in memory)."""
        return self._table(self._nav, "nav")

    def _table(self, kept: pd.DataFrame | None, name: str) -> pd.DataFrame:
        if kept is not None:
            return kept
        from cosim.io import read_table

        assert self.out is not None  # a run without a directory keeps its tables
        return read_table(self.out / f"{name}.parquet")

    @property
    def verdict(self) -> str:
        """One line: was the approach flown with integrity kept?"""
        return str(self.summary["verdict"])

    @property
    def integrity_kept(self) -> bool:
        """True when no epoch of any run had misleading or hazardously misleading information
        (epochs with PL > AL make the approach unavailable, not unsafe: :attr:`available`)."""
        return bool(self.summary["integrity_kept"])

    @property
    def available(self) -> bool:
        """True when, besides, PL ≤ AL at every epoch of every run."""
        return bool(self.summary["available"])

    def __str__(self) -> str:
        from cosim.runner import format_summary

        return format_summary(self.summary, self.out)

    def plot(self, kind: PlotKind = "errors") -> Figure:
        """A matplotlib figure of the run (shown inline in a notebook).

        ``"errors"``: N, E, D errors of the first runs with the filter's ±σ; ``"protection"``:
        VPL/LPL against VAL/LAL with |error|; ``"path-errors"``: TSE = FTE + NSE (closed loop).
        """
        from cosim.study import figures

        draw = {
            "errors": figures.draw_run_errors,
            "protection": figures.draw_run_protection,
            "path-errors": figures.draw_run_path_errors,
        }
        if kind not in draw:
            raise ValueError(f"kind = {kind!r}: one of {', '.join(draw)}")
        return draw[kind](self.nav)

    def report(self, directory: str | Path | None = None) -> Path:
        """Draw the figures and ``report.html`` (default ``out/report``); returns the HTML path."""
        from cosim.study.report import write_run_report

        if directory is None:
            if self.out is None:
                raise ValueError("the run wrote no directory (out=None): give report(directory)")
            directory = self.out / "report"
        html, _ = write_run_report(
            Path(directory), self.summary, self.scenario, self.nav, self.truth
        )
        return html


def run(
    scenario: Scenario | str | Path | None = None,
    runs: int = 1,
    seed: int | None = None,
    out: str | Path | None = None,
    progress: bool = True,
    *,
    mavlink: str | None = None,
    speed: float | None = None,
    telemetry_run: int | None = None,
) -> RunResult:
    """Fly one scenario end to end: ``runs`` Monte-Carlo runs of its sensors and navigator.

    Parameters
    ----------
    scenario : a ``Scenario`` (:func:`load_scenario`), a shipped name, a TOML path, or None
        (the default EDVE runway 26 approach).
    runs : Monte-Carlo runs (open loop: all share one cached flight).
    seed : the scenario's seed replaced (run ``i`` of seed ``s`` is the same in any batch).
    out : the run directory to write (``nav.parquet``, ``summary.json``, ``telemetry.tlog``, …);
        None writes nothing at all.
    progress : a progress bar on stderr.
    mavlink : also stream MAVLink 2 live to this pymavlink URL (``udpout:127.0.0.1:14550``).
    speed : pace the live stream at this multiple of real time (None: as fast as it runs).
    telemetry_run : which run is streamed and logged (default ``[telemetry] run``).

    Returns
    -------
    RunResult : the tables, the summary and the verdict.

    Raises
    ------
    InputError : a bad scenario, option or output directory (nothing already there is lost).
    """
    from cosim.flight import truth_to_table
    from cosim.runner import check_telemetry_run, run_directory, run_scenario

    sc = load_scenario(scenario)
    if seed is not None:
        sc = with_overrides(sc, {"scenario.seed": seed})
    check_telemetry_run(sc, runs, telemetry_run)
    out_dir = None if out is None else Path(out)
    with contextlib.nullcontext() if out_dir is None else run_directory(out_dir):
        r = run_scenario(
            sc,
            runs,
            out_dir,
            mavlink=mavlink,
            speed=speed,
            telemetry_run=telemetry_run,
            progress=progress,
        )
    return RunResult(sc, r.summary, truth_to_table(r.truth), r.gbas, r.nav, r.stats, out_dir)


# --- a campaign -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class CampaignResult:
    """A finished Monte-Carlo campaign (the paper's section IV), read from its directory.

    Attributes
    ----------
    summary : ``summary.json`` (cells, ``improvement_factor``, ``max_bridged_outage_s``,
        ``claims``, ``verdict``).
    cells : one row per cell (configuration × outage), indexed by the cell id.
    claims : one row per claim of the paper: ``claim, paper, measured, ci95, theory, unit,
        agrees``.
    runs : ``campaign.parquet``: one row per run × cell.
    out : the campaign directory; figures : the PNGs of ``out/report``; report_html : the page.
    """

    summary: dict[str, Any]
    cells: pd.DataFrame = field(repr=False)
    claims: pd.DataFrame = field(repr=False)
    runs: pd.DataFrame = field(repr=False)
    out: Path = Path(".")
    figures: tuple[Path, ...] = ()
    report_html: Path | None = None

    @property
    def verdict(self) -> str:
        """How many of the paper's claims cosim reproduced."""
        return str(self.summary["verdict"])

    @classmethod
    def from_directory(
        cls, directory: str | Path, summary: dict[str, Any] | None = None
    ) -> CampaignResult:
        """The result of a finished campaign directory (``cosim campaign --out DIR``).

        ``summary`` (default: its ``summary.json``) is the one the campaign just returned.
        """
        import pandas as pd

        from cosim.study.campaign import read_campaign

        d = Path(directory)
        done = read_campaign(d)
        summary = {**done["summary"], "out_dir": str(d)} if summary is None else summary
        cells = pd.DataFrame.from_dict(summary["cells"], orient="index").rename_axis("cell")
        html = d / "report" / "report.html"
        return cls(
            summary,
            cells,
            pd.DataFrame(summary["claims"]),
            done["campaign"],
            d,
            tuple(sorted((d / "report").glob("*.png"))),
            html if html.is_file() else None,
        )

    def __str__(self) -> str:
        from cosim.study.campaign import format_summary

        return format_summary(self.summary, self.out)


def campaign(
    scenario: Scenario | str | Path,
    runs: int | None = None,
    executor: Literal["local", "dask"] = "local",
    scheduler: str | None = None,
    out: str | Path | None = None,
    *,
    workers: int | None = None,
    chunk_runs: int | None = None,
    resume: bool = False,
    force: bool = False,
    progress: bool = True,
) -> CampaignResult:
    """Run (or resume) the Monte-Carlo sweep the scenario's ``[campaign]`` declares.

    Parameters
    ----------
    scenario : a ``Scenario``, shipped name or TOML path (``"edve-rwy26-outages"``: the paper).
    runs : runs per cell (default ``[campaign] runs``); chunk_runs : runs per chunk.
    executor : ``"local"`` (a process pool of ``workers``, default all cores) or ``"dask"``
        (``scheduler`` = ``"tcp://host:8786"``, or None for a local Dask cluster).
    out : the campaign directory (default ``runs/<scenario>-campaign-<UTC time>``); a campaign
        writes its chunks as it goes, so it always has one.
    resume : keep the finished chunks of this campaign in ``out``; force : take over a directory
        that holds another campaign.
    progress : a progress bar on stderr.

    Returns
    -------
    CampaignResult : the cell table, the claims, the figures of the report.
    """
    from cosim.errors import InputError
    from cosim.interrupts import sigterm_as_interrupt
    from cosim.io import default_run_dir, make_dirs
    from cosim.study.campaign import run_campaign
    from cosim.study.cells import campaign_base

    if resume and out is None:
        raise InputError("--resume needs --out DIR: the directory of the campaign to resume")
    sc = campaign_base(load_scenario(scenario), runs, chunk_runs)
    d = Path(out) if out is not None else default_run_dir(f"{sc.scenario.name}-campaign")
    created = out is None or not d.exists()
    make_dirs(d, "--out")
    try:
        with sigterm_as_interrupt():
            summary = run_campaign(sc, d, executor, scheduler, workers, resume, force, progress)
    finally:
        if created and d.is_dir() and not any(d.iterdir()):
            d.rmdir()  # refused before it wrote anything: no empty directory left
    return CampaignResult.from_directory(d, {**summary, "out_dir": str(d)})


# --- telemetry ------------------------------------------------------------------------------------


def replay(
    tlog: str | Path,
    to: str = "udpout:127.0.0.1:14550",
    speed: float = 1.0,
    *,
    from_s: float | None = None,
    to_s: float | None = None,
    progress: bool = False,
    resign: str | Path | None = None,
) -> ReplayStats:
    """Pace a telemetry log out to a ground tool by its own timestamps.

    Parameters
    ----------
    tlog : a ``telemetry.tlog`` (or any MAVLink ``.tlog``).
    to : pymavlink URL (QGroundControl and MAVProxy listen on ``udpout:127.0.0.1:14550``).
    speed : log seconds per wall second (``math.inf``: no pacing).
    from_s, to_s : only this window (s since the first packet).
    resign : a signing key file (as ``[telemetry] signing_key_file``): sign every packet again
        with fresh timestamps, for receivers that check MAVLink 2 signatures (a signed log is
        rejected by them more than a minute after it was written).

    Returns
    -------
    ReplayStats : packets sent, bad packets skipped, log and wall durations (``.as_dict()``).
    """
    from cosim.telemetry.replay import replay_log
    from cosim.telemetry.sinks import load_signing_key

    key = None if resign is None else load_signing_key(resign)
    return replay_log(
        Path(tlog), to, speed=speed, from_s=from_s, to_s=to_s, progress=progress, resign_key=key
    )
