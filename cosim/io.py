"""The run directory: reading and writing its Parquet, JSON and text files — the ground floor.

Every file is written to a temporary name beside its target and renamed into place, so a run
killed half-way never leaves a file that looks complete (docs/contracts.md, run directory).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from cosim.errors import InputError

# nav.parquet's stored precision (docs/performance.md): the positions float64 on a fine binary
# grid, every other real column float32 on a 2^-20 grid; rounding onto a binary grid zeroes the
# low significand bits, which the Parquet writer's byte-stream split and zstd then store in
# almost nothing.
POSITION_DEG_STEP = 2.0**-32  # lat_deg, lon_deg: within 2^-33 deg (1.3e-5 m) of the value
POSITION_M_STEP = 2.0**-20  # h_m: within 2^-21 m (0.5 µm)
REAL_STEP = 2.0**-20  # the float32 columns below 16 (m, m/s, deg, ratios); float32's 24 bits above
EXACT = frozenset({"t_s"})  # the truth's clock, float64 as computed
NAV_DICTIONARY = frozenset({"run", "t_s", "tse_vert_m", "tse_xtrack_m"})  # the same in every run


def on_grid(x: NDArray[np.float64], step: float) -> NDArray[np.float64]:
    """``x`` rounded to the nearest multiple of the binary ``step`` (NaN and inf kept)."""
    return np.round(x / step) * step


def stored_nav(df: pd.DataFrame) -> pd.DataFrame:
    """The ``nav`` table as ``nav.parquet`` stores it (and ``RunResult.nav`` holds it)."""
    out: dict[str, Any] = {}
    for name, col in df.items():
        x = col.to_numpy()
        if name in ("lat_deg", "lon_deg"):
            x = on_grid(x, POSITION_DEG_STEP)
        elif name == "h_m":
            x = on_grid(x, POSITION_M_STEP)
        elif name == "run":
            x = x.astype(np.int32)
        elif name == "excluded_imu":
            x = x.astype(np.int8)
        elif x.dtype == np.float64 and name not in EXACT:
            # onto the grid below 16 only: above, float32's own rounding is the one step (the
            # grid first, then float32, erred by up to 1.5 half-ulps, e.g. 1.57e-5 deg at 260°)
            x = np.where(np.abs(x) < 16.0, on_grid(x, REAL_STEP), x).astype(np.float32)
        out[name] = x
    return pd.DataFrame(out)


def parquet_options(
    schema: Any, dictionary: frozenset[str] = frozenset({"run", "t_s"})
) -> dict[str, Any]:
    """The writer's options: zstd; dictionary encoding for the integer, boolean and ``dictionary``
    columns (values repeated across runs), byte-stream split for the other real columns."""
    import pyarrow as pa

    real = [f.name for f in schema if pa.types.is_floating(f.type) and f.name not in dictionary]
    return {
        "compression": "zstd",
        "use_dictionary": [f.name for f in schema if f.name not in real],
        "use_byte_stream_split": real,
    }


LOCK_FILE = ".cosim.lock"


def _tmp(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temporary file + rename)."""
    make_dirs(path.parent)
    tmp = _tmp(path)
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path: Path, text: str) -> None:
    """Write UTF-8 text atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: Path, obj: Any) -> None:
    """Write an object as indented JSON atomically (NaN written as null)."""
    write_text_atomic(path, json.dumps(_jsonable(obj), indent=2, allow_nan=False) + "\n")


def write_parquet_atomic(path: Path, df: pd.DataFrame) -> None:
    """Write a table as Parquet atomically."""
    make_dirs(path.parent)
    tmp = _tmp(path)
    try:
        df.to_parquet(tmp, index=False)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


class ParquetParts:
    """A Parquet table written part by part (one row group each) to a temporary name beside
    ``path`` and renamed into place by :meth:`commit`: a table of any length with one part in
    memory. :meth:`abort` (or leaving a ``with`` block by an exception) removes the partial file.
    Every part must have the first part's columns and types."""

    def __init__(self, path: Path, dictionary: frozenset[str] = frozenset({"run", "t_s"})) -> None:
        self.path, self._tmp = path, _tmp(path)
        self._dictionary = dictionary
        self._writer: Any = None

    def write(self, df: pd.DataFrame) -> None:
        """Append the rows of ``df``."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.Table.from_pandas(df, preserve_index=False)
        if self._writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            options = parquet_options(table.schema, self._dictionary)
            self._writer = pq.ParquetWriter(self._tmp, table.schema, **options)
        self._writer.write_table(table)

    def commit(self) -> None:
        """Close the file and rename it into place."""
        if self._writer is None:
            raise ValueError(f"{self.path}: no part was written")
        self._writer.close()
        self._writer = None
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        """Close and remove the partial file (what was at ``path`` before stays)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> ParquetParts:
        return self

    def __exit__(self, exc_type: Any, *_: Any) -> None:
        if exc_type is not None:
            self.abort()


def read_table(path: Path) -> pd.DataFrame:
    """Read a Parquet table of a run or campaign directory."""
    return pd.read_parquet(path)


def sha256_file(path: Path) -> str:
    """The SHA-256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def default_run_dir(scenario_name: str, root: Path = Path("runs")) -> Path:
    """A new directory ``runs/<scenario>-<UTC timestamp>`` (docs/contracts.md, run directory),
    created here: a second command started in the same second gets ``…-2`` (``mkdir`` is atomic,
    so two commands never share one)."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    base = root / f"{scenario_name}-{stamp}"
    for i in range(1, 10_000):
        path = base if i == 1 else base.with_name(f"{base.name}-{i}")
        try:
            make_dirs(path, "--out", exist_ok=False)
            return path
        except FileExistsError:
            continue
    raise InputError(f"{root}: no free run directory name {base.name}-N; give --out")


def make_dirs(path: Path, flag: str = "", exist_ok: bool = True) -> None:
    """``mkdir -p`` whose failure is bad input: one line naming the path (and the option that
    gave it, ``flag``): a file in the way, no permission, a read-only or virtual file system."""
    name = f"{flag} {path}".strip()
    try:
        path.mkdir(parents=True, exist_ok=exist_ok)
    except FileExistsError:
        if not exist_ok:
            raise
        if not path.is_dir():
            raise InputError(f"{name}: exists and is not a directory") from None
    except NotADirectoryError:
        raise InputError(f"{name}: a file is in the way (not a directory)") from None
    except OSError as exc:
        raise InputError(f"{name}: cannot create the directory ({exc.strerror})") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise InputError(f"{name}: not writable")


@contextlib.contextmanager
def directory_lock(directory: Path, what: str) -> Iterator[None]:
    """Hold ``directory``'s lock while a command writes into it; refuse (:class:`InputError`) a
    directory another cosim process holds.

    The lock is ``flock`` on ``.cosim.lock``: the kernel releases it when the holder dies, even by
    SIGKILL, so a killed command never leaves a stale lock. The file is removed on release.
    """
    make_dirs(directory)
    path = directory / LOCK_FILE
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise InputError(f"{directory}: cannot write here ({exc.strerror})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise
            try:
                holder = path.read_text(encoding="utf-8").strip() or "?"
            except OSError:
                holder = "?"
            raise InputError(
                f"{directory}: another {what} (pid {holder}) is writing into it; wait for it "
                "or choose another directory"
            ) from None
        try:  # the holder before us may have removed the file we opened: lock the one there
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        yield
    finally:
        path.unlink(missing_ok=True)
        os.close(fd)


def _jsonable(obj: Any) -> Any:
    """Plain JSON types: numpy scalars to Python, NaN/inf to None, keys to strings."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item):  # numpy scalar
        obj = obj.item()
    if isinstance(obj, float) and (obj != obj or obj in (float("inf"), float("-inf"))):
        return None
    return obj


def to_json_text(obj: Any) -> str:
    """One-line JSON of a summary object (for ``--json`` on stdout)."""
    return json.dumps(_jsonable(obj), allow_nan=False)
