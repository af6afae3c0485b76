"""The ``cosim`` command line: argument parsing and printing only; the work is the public API's
(:mod:`cosim.api`: ``cosim.run``, ``cosim.campaign``, ``cosim.replay``) and the report's.

Exit status: 0 success, 1 a run that could not finish (or a failed verdict where a command says
so), 2 bad input (scenario, file, option) with one clear message and never a traceback.
"""

from __future__ import annotations

import argparse
import atexit
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

from cosim import __version__
from cosim.errors import CosimError, InputError
from cosim.heap import keep_freed_memory


def _emit(summary: dict[str, Any], text: str, as_json: bool) -> None:
    from cosim.io import to_json_text

    print(to_json_text(summary) if as_json else text)


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be > 0")
    return v


def _int_at_least(minimum: int) -> Callable[[str], int]:
    """An argparse type: a whole number ≥ ``minimum``."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if v < minimum:
            raise argparse.ArgumentTypeError(f"{text!r} must be ≥ {minimum}")
        return v

    return parse


_positive_int, _non_negative_int = _int_at_least(1), _int_at_least(0)


def _since_start_s(main_started: float) -> float:
    """Wall seconds since this process started (Linux: its start time in ``/proc``), else since
    :func:`main` was entered (``main_started``, a ``time.perf_counter``)."""
    try:
        fields = Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()
        uptime_s = float(Path("/proc/uptime").read_text().split()[0])
        return uptime_s - int(fields[19]) / os.sysconf("SC_CLK_TCK")  # field 22: starttime
    except (OSError, ValueError, IndexError):
        return time.perf_counter() - main_started


# --- commands ---------------------------------------------------------------------------------


def _cmd_run(a: argparse.Namespace) -> int:
    import cosim
    from cosim.interrupts import sigterm_as_interrupt
    from cosim.io import default_run_dir
    from cosim.runner import format_summary

    paced = "--realtime" if a.realtime else "--speed" if a.speed is not None else None
    if paced and a.mavlink is None:
        raise InputError(f"{paced} paces the live MAVLink stream: give --mavlink URL too")
    sc = cosim.load_scenario(a.scenario)
    with sigterm_as_interrupt():  # a run stopped by SIGTERM cleans up as after Ctrl-C
        result = cosim.run(
            sc,
            runs=a.runs,
            seed=a.seed,
            out=a.out or default_run_dir(sc.scenario.name),
            progress=not (a.json or a.no_progress),
            mavlink=a.mavlink,
            speed=1.0 if a.realtime else a.speed,
            telemetry_run=a.telemetry_run,
        )
    # the wall time a user waited: interpreter, imports, the flight, the runs and the files (the
    # summary's wall_s starts when the runs do)
    waited = {**result.summary, "wall_s": _since_start_s(a.started)}
    _emit(result.summary, format_summary(waited, result.out), a.json)
    return 0 if result.integrity_kept or not a.strict else 1


def _cmd_campaign(a: argparse.Namespace) -> int:
    import cosim

    result = cosim.campaign(
        a.scenario,
        runs=a.runs,
        executor=a.executor,
        scheduler=a.scheduler,
        out=a.out,
        workers=a.workers,
        chunk_runs=a.chunk_runs,
        resume=a.resume,
        force=a.force,
        progress=not (a.json or a.no_progress),
    )
    _emit(result.summary, str(result), a.json)
    return 0


def _cmd_replay(a: argparse.Namespace) -> int:
    import cosim

    stats = cosim.replay(
        a.tlog,
        to=a.to,
        speed=a.speed,
        from_s=a.from_s,
        to_s=a.to_s,
        progress=not (a.json or a.no_progress),
        resign=a.resign,
    )
    summary = stats.as_dict()
    text = (
        f"replayed {summary['packets']} packets to {a.to} "
        f"({summary['bad_packets']} bad packets skipped)"
    )
    _emit(summary, text, a.json)
    return 0


def _cmd_report(a: argparse.Namespace) -> int:
    from cosim.study.report import report_command

    summary, text = report_command(Path(a.dir))
    _emit(summary, text, a.json)
    return 0


def _cmd_density(a: argparse.Namespace) -> int:
    from cosim.study.density import format_density_summary, run_density_study

    result = run_density_study(
        T_s=a.T_s,
        imu_counts=a.imu_counts,
        convention=a.convention,
        out_dir=Path(a.out) if a.out else None,
    )
    _emit(result, format_density_summary(result), a.json)
    return 0


def _cmd_scenarios(a: argparse.Namespace) -> int:
    from cosim.scenario import load_scenario, shipped_scenarios

    rows = []
    for path in shipped_scenarios():
        sc = load_scenario(path)
        rows.append(
            {
                "name": path.stem,
                "path": str(path),
                "aircraft": Path(sc.aircraft.model).name,
                "description": sc.scenario.description,
            }
        )
    width = max((len(r["name"]) for r in rows), default=0)
    wide = max((len(r["aircraft"]) for r in rows), default=0)
    text = "\n".join(
        f"{r['name']:<{width}}  {r['aircraft']:<{wide}}  {r['description']}" for r in rows
    )
    _emit({"scenarios": rows}, text, a.json)
    return 0


def _cmd_warmup(a: argparse.Namespace) -> int:
    from cosim.warmup import format_warmup, warm_kernels

    summary = warm_kernels()
    _emit(summary, format_warmup(summary), a.json)
    return 0


def _cmd_bench(a: argparse.Namespace) -> int:
    from cosim.bench import run_bench

    summary, text = run_bench(runs=a.runs, duration_s=a.duration_s)
    _emit(summary, text, a.json)
    return 0


# --- parser -----------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every ``cosim`` command (docs/contracts.md, command line)."""
    p = argparse.ArgumentParser(
        prog="cosim",
        description="Flight-dynamics co-simulation for redundant inertial-aided GBAS approaches.",
    )
    p.add_argument("--version", action="version", version=f"cosim {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)

    def add(
        name: str, func: Callable[[argparse.Namespace], int], help_: str
    ) -> argparse.ArgumentParser:
        sp = sub.add_parser(name, help=help_, description=help_)
        sp.set_defaults(func=func)
        sp.add_argument("--json", action="store_true", help="print one JSON object on stdout")
        return sp

    r = add("run", _cmd_run, "fly one scenario end to end and write its run directory")
    r.add_argument(
        "scenario",
        nargs="?",
        default=None,
        help="scenario file or shipped name (default: the EDVE RWY 26 approach)",
    )
    r.add_argument("--out", metavar="DIR", help="run directory (default runs/<scenario>-<time>)")
    r.add_argument(
        "--runs",
        type=_positive_int,
        default=1,
        metavar="N",
        help="Monte-Carlo runs sharing the flight (default 1)",
    )
    r.add_argument(
        "--seed",
        type=_non_negative_int,
        default=None,
        metavar="S",
        help="override the scenario seed",
    )
    r.add_argument(
        "--mavlink", metavar="URL", help="also stream MAVLink live, e.g. udpout:127.0.0.1:14550"
    )
    r.add_argument("--realtime", action="store_true", help="pace the live stream in real time")
    r.add_argument(
        "--speed",
        type=_positive_float,
        default=None,
        metavar="X",
        help="pace the live stream at X times real time",
    )
    r.add_argument(
        "--telemetry-run",
        type=_non_negative_int,
        default=None,
        metavar="N",
        help="which run to stream and log (default: the scenario's, run 0)",
    )
    r.add_argument(
        "--strict",
        action="store_true",
        help="exit 1 when integrity is not kept: misleading information at some epoch (for scripts)",
    )
    r.add_argument("--no-progress", action="store_true", help="no progress bar")

    c = add("campaign", _cmd_campaign, "Monte-Carlo sweep declared in the scenario's [campaign]")
    c.add_argument("scenario", help="scenario file or shipped name")
    c.add_argument("--out", metavar="DIR", help="campaign directory")
    c.add_argument("--runs", type=_positive_int, default=None, metavar="N", help="runs per cell")
    c.add_argument("--executor", choices=["local", "dask"], default="local")
    c.add_argument("--scheduler", metavar="ADDR", help="dask scheduler, e.g. tcp://host:8786")
    c.add_argument(
        "--workers",
        type=_positive_int,
        default=None,
        metavar="N",
        help="local processes (default: all cores)",
    )
    c.add_argument(
        "--chunk-runs",
        type=_positive_int,
        default=None,
        metavar="N",
        help="runs per chunk (default from the scenario)",
    )
    c.add_argument("--resume", action="store_true", help="skip chunks already finished")
    c.add_argument("--force", action="store_true", help="overwrite another campaign's directory")
    c.add_argument("--no-progress", action="store_true", help="no progress bar")

    rp = add("replay", _cmd_replay, "pace a telemetry log out to ground tools")
    rp.add_argument("tlog", help="a .tlog file")
    rp.add_argument(
        "--to",
        default="udpout:127.0.0.1:14550",
        metavar="URL",
        help="pymavlink URL (default udpout:127.0.0.1:14550)",
    )
    rp.add_argument(
        "--speed",
        type=_positive_float,
        default=1.0,
        metavar="X",
        help="replay speed factor (default 1.0)",
    )
    rp.add_argument("--from-s", type=float, default=None, help="start of the window [s of log]")
    rp.add_argument("--to-s", type=float, default=None, help="end of the window [s of log]")
    rp.add_argument(
        "--resign",
        metavar="KEY",
        help="sign every packet again with this key file and fresh timestamps (a signed log is "
        "rejected by receivers more than a minute after it was written)",
    )
    rp.add_argument("--no-progress", action="store_true", help="no progress output")

    rep = add("report", _cmd_report, "figures and claims table from a run or campaign directory")
    rep.add_argument("dir", help="run or campaign directory")

    d = add("density", _cmd_density, "Kolmogorov forward equation study (paper Fig. 1-2)")
    d.add_argument(
        "--T-s",
        dest="T_s",
        type=_positive_float,
        nargs="+",
        default=[1.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0],
        metavar="T",
        help="coast durations [s] for VPL_INS(T)",
    )
    d.add_argument(
        "--imu-counts",
        type=_positive_int,
        nargs="+",
        default=[1, 3],
        metavar="K",
        help="numbers of averaged accelerometers",
    )
    d.add_argument(
        "--convention",
        choices=["stationary", "diffusion"],
        default="diffusion",
        help="read sigma_b1 as eq. (7) literally, the diffusion coefficient (default, as the "
        "paper's Fig. 1-2), or as the stationary std of the Gauss-Markov bias",
    )
    d.add_argument("--out", metavar="DIR", help="write figures and JSON here")

    add("scenarios", _cmd_scenarios, "list the shipped scenarios")

    add("warmup", _cmd_warmup, "compile the numba kernels into their cache (the end of an install)")

    b = add("bench", _cmd_bench, "the performance benchmark")
    b.add_argument(
        "--runs",
        type=_positive_int,
        default=1000,
        metavar="N",
        help="Monte-Carlo runs for the throughput figure (default 1000)",
    )
    b.add_argument(
        "--duration-s",
        type=_positive_float,
        default=None,
        help="simulated seconds (default: the default scenario's)",
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """The ``cosim`` command (:func:`console` runs it as the process); returns the exit status."""
    started = time.perf_counter()
    parser = build_parser()
    args = parser.parse_args(argv)
    args.started = started
    try:
        return int(args.func(args))
    except InputError as exc:
        print(f"cosim {args.command}: error: {exc}", file=sys.stderr)
        return InputError.exit_status
    except CosimError as exc:
        print(f"cosim {args.command}: error: {exc}", file=sys.stderr)
        return CosimError.exit_status
    except KeyboardInterrupt:
        print(f"cosim {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (cosim scenarios | head -3): not an error
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # nothing more to flush at exit
        return 141  # 128 + SIGPIPE, as a shell reports it


def console() -> NoReturn:
    """The ``cosim`` console script and ``python -m cosim``: :func:`main`, and the process ends
    there. The interpreter's own teardown (freeing every module, numba's compiled code, pandas
    and pyarrow) costs about 0.5 s of CPU after a run (a warm ``cosim run``: 3.5 → 3.0 s,
    measured) and does nothing a finished command needs, so it is skipped: the exit handlers
    run and the output is flushed first, and a process with another thread still alive that is
    not a daemon ends the ordinary way. A daemon thread (tqdm's monitor, started with a progress
    bar) does not keep the interpreter either: it is stopped at exit whichever way. The process is
    cosim's, so it keeps freed memory for its later arrays (:func:`cosim.heap.keep_freed_memory`)."""
    keep_freed_memory()
    status = main()
    others = (t for t in threading.enumerate() if t is not threading.main_thread())
    if any(t.is_alive() and not t.daemon for t in others):
        raise SystemExit(status)
    atexit._run_exitfuncs()
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except BrokenPipeError:  # the reader went away before the last output: as in main
        status = 141
    os._exit(status)
