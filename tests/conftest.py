"""Session-wide fixtures: one cache of flown truths for the whole test session."""

import os

import pytest


@pytest.fixture(scope="session", autouse=True)
def _truth_cache(tmp_path_factory):
    """Flights are cached per scenario; the session shares one cache directory (and so do the
    subprocesses the tests start, through the environment)."""
    path = os.environ.get("COSIM_CACHE_DIR") or str(tmp_path_factory.mktemp("cosim-cache"))
    os.environ["COSIM_CACHE_DIR"] = path
    yield path
