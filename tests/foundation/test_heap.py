"""cosim's own processes keep freed memory for the next chunk's arrays (cosim/heap.py): a large
array allocated again after it was freed is served from the kept heap, not from new pages."""

import subprocess
import sys

import pytest

# in a fresh interpreter: a 96 MiB array written, freed and allocated again three times; the
# page faults of the last two (first touches of new pages: 24,576 each without the setting)
PROBE = """
import resource, sys
import cosim
import numpy as np
from cosim.heap import keep_freed_memory
kept = keep_freed_memory() if sys.argv[1] == "keep" else None
faults = []
for _ in range(3):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    a = np.empty(96 << 17)
    a[:] = 1.0
    del a
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print(kept, faults[1] + faults[2])
"""
PAGES = 2 * (96 << 20) // 4096  # the two later arrays' 4 KiB pages


def _probe(mode: str) -> tuple[str, int]:
    out = subprocess.run(
        [sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True
    )
    kept, faults = out.stdout.split()
    return kept, int(faults)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc only")
def test_freed_memory_is_kept_for_the_next_allocation():
    # without the setting glibc maps every 96 MiB array anew (above its 32 MiB mmap threshold),
    # and each of its pages faults on the first write; with it the later two reuse the first's
    # memory: a few faults, not tens of thousands (the bounds leave a factor 10 either side)
    assert _probe("default") == ("None", pytest.approx(PAGES, rel=0.1))
    kept, faults = _probe("keep")
    assert kept == "True" and faults < PAGES // 10
