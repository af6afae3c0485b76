"""Signals as a Python ``KeyboardInterrupt``: a run or campaign stopped by SIGTERM cleans up as
after Ctrl-C (its partial files removed, every finished campaign chunk kept for ``--resume``)."""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterator
from typing import Any


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """In the main thread, SIGTERM and SIGINT raise KeyboardInterrupt (the campaign stops its
    workers and the command exits 130; every finished chunk is kept for --resume).

    A signal that lands while numba loads or compiles a kernel is handled inside llvmlite's
    ctypes callback, and ctypes swallows an exception raised there ("Exception ignored on
    calling ctypes callback function"): the run went on to its end (exit 0, measured in 1 of 3
    SIGTERMs). Such a signal is sent again 50 ms later, once the callback has returned."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: Any) -> None:
        f = frame
        while f is not None:
            if "llvmlite" in f.f_code.co_filename:
                threading.Timer(0.05, os.kill, (os.getpid(), signum)).start()
                return
            f = f.f_back
        raise KeyboardInterrupt(f"signal {signum}")

    previous = {s: signal.signal(s, interrupt) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
