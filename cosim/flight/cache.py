"""Truth cache: a campaign flies each approach once (DESIGN.md principle 3).

The key is a SHA-256 of the flight-relevant scenario fields — ``[approach]``, ``[aircraft]``
(without the GNSS antenna lever arm and the guidance mode, which do not change the truth flight),
``[environment]``, ``[scenario] duration_s`` and ``[imu] rate_hz`` — and of the flight code (the
bytes of its modules) and the JSBSim version. The entry is one ``.npz`` written atomically
(temporary file + rename), so a killed run never leaves an entry that looks complete.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from pathlib import Path
from typing import Any

import jsbsim
import numpy as np

from cosim import io as cio
from cosim.flight.flight import fly
from cosim.flight.truth import Truth, truth_from_arrays, truth_to_arrays

_NOT_FLIGHT = {"gnss_antenna_b_m", "guidance"}
_FLIGHT_CODE = ("flight.py", "autopilot.py", "fdm.py", "trim.py", "truth.py")


def _code_digest() -> str:
    """SHA-256 of the modules that produce the truth: a changed flight is flown again."""
    h = hashlib.sha256()
    for name in _FLIGHT_CODE:
        h.update((Path(__file__).parent / name).read_bytes())
    return h.hexdigest()


def flight_key(scenario: Any) -> str:
    """Hex SHA-256 of the fields that determine the flown truth."""
    aircraft = {k: v for k, v in scenario.aircraft.model_dump().items() if k not in _NOT_FLIGHT}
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


def cache_path(scenario: Any, cache_dir: Path) -> Path:
    """Where the truth of ``scenario`` is cached in ``cache_dir``."""
    return Path(cache_dir) / f"truth-{flight_key(scenario)[:24]}.npz"


def cached_truth(scenario: Any, cache_dir: Path, progress: bool = False) -> Truth:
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
