"""cosim keeps numpy from asking for transparent huge pages unless the user chose otherwise
(cosim/__init__.py): on demand compaction stalled first touches of the records a campaign
allocates each chunk (docs/performance.md)."""

import os
import subprocess
import sys

# in a fresh interpreter: import cosim, then numpy; read numpy's setting (setting it returns the
# previous one)
PROBE = """
import cosim
import numpy
core = numpy._core if hasattr(numpy, "_core") else numpy.core  # numpy 2, or 1.26
print(core.multiarray._set_madvise_hugepage(False))
"""


def _probe(env: dict[str, str]) -> str:
    out = subprocess.run(
        [sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True
    )
    return out.stdout.strip()


def test_numpy_asks_for_no_huge_pages_by_default():
    env = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
    assert _probe(env) == "False"


def test_the_users_setting_wins():
    assert _probe({**os.environ, "NUMPY_MADVISE_HUGEPAGE": "1"}) == "True"
