"""Freed memory kept in a process cosim owns, for the next chunk's arrays (glibc's malloc).

A campaign's worker and a chunked ``cosim run --runs N`` allocate the same large arrays for every
chunk: the records (270 MB at 250 runs), the errors' temporaries. glibc serves an allocation above
its mmap threshold (at most 32 MB by default) with a fresh mapping and unmaps it when it is freed,
so every chunk writes into new pages: about 130,000 page faults a chunk of 250 runs, 2 µs each on
a virtual machine, 36–45 ns of system CPU per run·step (docs/performance.md, "Memory kept between
chunks"). With the threshold above any array and the heap's trim threshold above a chunk's peak,
freed memory stays in the heap and the next chunk's arrays reuse it; the peak is the same, since
each chunk allocates again what the last one freed.

The setting is the whole process's, so only processes cosim starts and ends take it (the
``cosim`` command, the local pool's workers): a caller of the API keeps its own allocator as it
was.
"""

from __future__ import annotations

import ctypes
import sys

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc <malloc.h>
MMAP_THRESHOLD_BYTES = 1 << 30  # served from the heap below 1 GiB (glibc ≥ 2.35 takes any size)
TRIM_THRESHOLD_BYTES = 1 << 31  # the heap's free top returned to the kernel only above 2 GiB
GLIBC_MAX_MMAP_THRESHOLD_BYTES = 32 << 20  # older glibc refuses more (DEFAULT_MMAP_THRESHOLD_MAX)


def keep_freed_memory() -> bool:
    """Have glibc's ``malloc`` keep freed memory for the process's next allocations instead of
    unmapping it (``mallopt``); returns whether it took the setting (False off glibc)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # no C library to ask, or not one with mallopt
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    mmap_ok = mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) or mallopt(
        M_MMAP_THRESHOLD, GLIBC_MAX_MMAP_THRESHOLD_BYTES
    )
    return bool(mmap_ok) and bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))
