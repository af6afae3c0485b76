"""Scoring test helpers: what ``cosim.metrics`` reduces the outage reports to, by hand."""

import numpy as np

from cosim.nav.scoring import outage_reports


def longest_bridged_outage_s(t_s, gbas_available, vpl_m, val_m, lpl_m=None, lal_m=None):
    """(R,) the longest outage of each run with PL ≤ AL throughout [s] (0 if none)."""
    avail = np.atleast_2d(np.asarray(gbas_available, dtype=bool))
    best = np.zeros(avail.shape[0])
    for rep in outage_reports(t_s, avail, vpl_m, val_m, lpl_m, lal_m):
        if rep.bridged:
            best[rep.run] = max(best[rep.run], rep.duration_s)
    return best
