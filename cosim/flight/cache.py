"""Truth cache: a campaign flies each approach once (docs/truth.md).

The key is a SHA-256 of the flight-relevant scenario fields — ``[approach]``, ``[aircraft]``
with its installation as resolved (without where the GNSS antenna and the IMUs sit and the
guidance mode, which do not change the truth flight; with the bytes of the aircraft's own JSBSim
files when it brings them), ``[environment]``, ``[scenario] duration_s`` and ``[imu] rate_hz`` —
and of the flight code and the JSBSim version. The flight code is every ``cosim`` module the
flight imports, found by following the import statements of :func:`~cosim.flight.flight.fly`'s
module transitively (not a typed list, which went stale: it missed ``approach.py`` and
``geo.py``), so editing any of them flies the approach again. The entry is one ``.npz`` written
atomically
(temporary file + rename), so a killed run never leaves an entry that looks complete.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib.util
import io
import json
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING

import jsbsim
import numpy as np

from cosim import io as cio
from cosim.flight.flight import fly
from cosim.flight.truth import Truth, truth_from_arrays, truth_to_arrays

if TYPE_CHECKING:
    from cosim.scenario import Scenario

_NOT_FLIGHT = {"guidance", "imu_set", "installation"}  # [aircraft] keys
_NOT_FLIGHT_INSTALLATION = {"gnss_antenna", "imu_sets", "description"}


def _is_module(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except ModuleNotFoundError:
        return False


def _executed_nodes(tree: ast.AST) -> list[ast.AST]:
    """Every node of ``tree`` except the bodies of ``if TYPE_CHECKING:`` (imports for types only)."""
    out: list[ast.AST] = []
    todo = [tree]
    while todo:
        node = todo.pop()
        out.append(node)
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            todo.extend(node.orelse)
            continue
        todo.extend(ast.iter_child_nodes(node))
    return out


def _imported_cosim_modules(name: str, source: bytes) -> set[str]:
    """The ``cosim`` modules that the source of module ``name`` imports when it runs (at any
    nesting level; not those imported for type checking only).

    ``from pkg import x`` names the submodule ``pkg.x`` where that is a module, else ``pkg``.
    """
    package = name.rpartition(".")[0]
    out: set[str] = set()
    for node in _executed_nodes(ast.parse(source)):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the package, up level - 1
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parts, base] if base else parts)
            for a in node.names:
                sub = f"{base}.{a.name}"
                out.add(sub if _is_module(sub) else base)
    return {m for m in out if m == "cosim" or m.startswith("cosim.")}


def flight_sources() -> dict[str, Path]:
    """Module name -> source file of every ``cosim`` module the flight imports, transitively."""
    seen: dict[str, Path] = {}
    todo = [fly.__module__]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        spec = importlib.util.find_spec(name)
        if spec is None or spec.origin is None:
            raise RuntimeError(f"truth cache: cannot locate the source of {name}")
        seen[name] = Path(spec.origin)
        todo.extend(_imported_cosim_modules(name, seen[name].read_bytes()) - seen.keys())
    return dict(sorted(seen.items()))


@functools.cache
def _code_digest() -> str:
    """SHA-256 of the modules that produce the truth: a changed flight is flown again."""
    h = hashlib.sha256()
    for name, path in flight_sources().items():
        h.update(name.encode("utf-8"))
        h.update(path.read_bytes())
    return h.hexdigest()


def _model_files_digest(directory: Path) -> str:
    """SHA-256 of an aircraft directory's own JSBSim files (``*.xml`` anywhere below it)."""
    h = hashlib.sha256()
    for path in sorted(Path(directory).rglob("*.xml")):
        h.update(str(path.relative_to(directory)).encode("utf-8"))
        h.update(path.read_bytes())
    return h.hexdigest()


def flight_key(scenario: Scenario) -> str:
    """Hex SHA-256 of the fields that determine the flown truth."""
    ac = scenario.aircraft
    aircraft = {k: v for k, v in ac.model_dump().items() if k not in _NOT_FLIGHT}
    inst = ac.resolved
    aircraft["installation"] = inst.model_dump(exclude=_NOT_FLIGHT_INSTALLATION)
    if inst.jsbsim.source == "directory":
        aircraft["model_files"] = _model_files_digest(ac.directory)
    fields = {
        "approach": scenario.approach.model_dump(),
        "aircraft": aircraft,
        "environment": scenario.environment.model_dump(),
        "duration_s": scenario.scenario.duration_s,
        "imu_rate_hz": scenario.imu.rate_hz,
        "flight_code": _code_digest(),
        "jsbsim": jsbsim.__version__,
    }
    text = json.dumps(fields, sort_keys=True, default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def cache_path(scenario: Scenario, cache_dir: Path) -> Path:
    """Where the truth of ``scenario`` is cached in ``cache_dir``."""
    return Path(cache_dir) / f"truth-{flight_key(scenario)[:24]}.npz"


def cached_truth(scenario: Scenario, cache_dir: Path, progress: bool = False) -> Truth:
    """The truth of ``scenario``: read from ``cache_dir`` if flown before, else flown and stored.

    An unreadable entry (truncated, foreign) is flown again and replaced.
    """
    path = cache_path(scenario, cache_dir)
    if path.is_file():
        try:
            with np.load(path, allow_pickle=False) as z:
                return truth_from_arrays(dict(z))
        except (OSError, ValueError, KeyError, zipfile.BadZipFile):
            pass
    truth = fly(scenario, progress=progress)
    buf = io.BytesIO()
    np.savez(buf, allow_pickle=False, **truth_to_arrays(truth))
    cio.write_bytes_atomic(path, buf.getvalue())
    return truth
