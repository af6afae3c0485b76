"""cosim runs numpy's OpenBLAS on one thread unless the user chose otherwise (cosim/__init__.py):
its pool's threads spin between cosim's small products and take CPU from the other campaign
worker (docs/performance.md)."""

import os
import subprocess
import sys

# in a fresh interpreter: import cosim, then numpy; ask the OpenBLAS numpy loaded for its threads
PROBE = """
import ctypes, os
import cosim
import numpy
lib = next((line.split()[-1] for line in open("/proc/self/maps") if "openblas" in line), None)
threads = None
if lib is not None:
    blas = ctypes.CDLL(lib)
    for name in ("scipy_openblas_get_num_threads64_", "openblas_get_num_threads64_",
                 "openblas_get_num_threads"):
        if hasattr(blas, name):
            threads = getattr(blas, name)()
            break
print(os.environ.get("OPENBLAS_NUM_THREADS"), threads)
"""


def _probe(env: dict[str, str]) -> tuple[str, str]:
    out = subprocess.run(
        [sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True
    )
    setting, threads = out.stdout.split()
    return setting, threads


def test_openblas_runs_one_thread_by_default():
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    setting, threads = _probe(env)
    assert setting == "1"
    assert threads in ("1", "None")  # None: this numpy has no OpenBLAS to ask


def test_the_users_setting_wins():
    setting, threads = _probe({**os.environ, "OPENBLAS_NUM_THREADS": "2"})
    assert setting == "2"
    assert threads in ("2", "None")
