"""Shared fixtures of the campaign tests: a private truth cache with the short test scenario,
and the reference campaign every other campaign must reproduce exactly."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
from support.campaign import SCENARIO, strict_chunk

from cosim.scenario import load_scenario
from cosim.study import campaign as cmp


@pytest.fixture(scope="module")
def env(tmp_path_factory: pytest.TempPathFactory):
    """A private truth cache (also for subprocesses) and the test scenario file."""
    root = tmp_path_factory.mktemp("campaign")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("COSIM_CACHE_DIR", str(root / "cache"))
        path = root / "campaign-test.toml"
        path.write_text(SCENARIO, encoding="utf-8")
        yield SimpleNamespace(root=root, scenario=path)


@pytest.fixture(scope="module")
def reference(env):
    """The uninterrupted campaign every other one must reproduce exactly."""
    out = env.root / "reference"
    sc = load_scenario(env.scenario)
    summary = cmp.run_campaign(sc, out, workers=2, chunk_fn=strict_chunk, report=False)
    return SimpleNamespace(dir=out, summary=summary, tables=cmp.read_campaign(out))
