"""The campaign's verdicts on the paper: improvement factors, bridged outages, the claims table.

Everything here is a pure function of ``campaign.parquet`` (one row per run × cell). Runs are
paired across cells (common random numbers: run ``i`` uses the same seeds in every cell), so the
95 % intervals come from a *paired* bootstrap over runs (the same resampled runs in every cell),
with a fixed seed so that the summary is reproducible. Binomial proportions use the exact
Clopper–Pearson interval, which stays meaningful when nothing was observed.

Theory: averaging ``K`` independent, identical IMUs divides every white and Gauss–Markov error
by √K (paper section II.B), so the free-inertial position error of K = 3 against
K = 1 tends to √3 ≈ 1.73 when the IMU errors dominate; the paper measured "about 2".
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from scipy import stats

from cosim.study.cells import CellKind

BOOTSTRAP_SEED = 20101208  # fixed: the NAVITEC 2010 workshop day; the summary is reproducible
PAPER_FACTOR = 2.0  # abstract and section IV.A: "an average factor of two"
PAPER_BRIDGED_S = {3: 10.0, 1: 5.0}  # section IV.C: PL ≤ AL up to 10 s (K = 3) and 5 s (K = 1)
IMPROVEMENT_METRIC = "coast_err_pos_max_m"  # the position error of an outage: its 3-D maximum
FREE_INERTIAL_METRIC = "coast_err_pos_mean_m"  # Fig. 3: the time mean over the whole coast
# per-run "every outage bridged": the paper's criterion (section III considers only the VPL;
# Fig. 6-7 compare it with the VAL) and cosim's stricter one (``cosim.metrics.run_statistics``)
BRIDGED_COLUMNS = {"vertical": "bridged_vert", "both": "bridged"}
BRIDGED_LABELS = {"vertical": "VPL ≤ VAL", "both": "VPL ≤ VAL and LPL ≤ LAL"}


def bootstrap_indices(n_runs: int, samples: int) -> NDArray[np.int64]:
    """``(samples, n_runs)`` resampled run positions (with replacement, fixed seed)."""
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    return rng.integers(0, n_runs, size=(samples, n_runs))


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Exact binomial interval of ``k`` successes in ``n`` trials."""
    a = 1.0 - level
    lo = 0.0 if k == 0 else float(stats.beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(stats.beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def _ci(values: NDArray[np.float64]) -> list[float]:
    return [float(np.percentile(values, 2.5)), float(np.percentile(values, 97.5))]


def first_configuration(df: pd.DataFrame, imu_count: int) -> str | None:
    """The first configuration (in table order) with ``imu_count`` IMUs, or None."""
    names = df.loc[df["imu_count"] == imu_count, "configuration"]
    return str(names.iloc[0]) if len(names) else None


def _paired(df: pd.DataFrame, kind: CellKind, metric: str, a: str, b: str) -> dict[float, Any]:
    """Per outage duration: the metric of configurations ``a`` and ``b``, aligned by run."""
    out = {}
    cells = df[df["kind"] == kind.value]
    for d, g in cells.groupby("outage_s", sort=True):
        xa = g[g["configuration"] == a].set_index("run")[metric]
        xb = g[g["configuration"] == b].set_index("run")[metric]
        both = xa.index.intersection(xb.index)
        out[float(d)] = (xa.loc[both].to_numpy(float), xb.loc[both].to_numpy(float))
    return out


def improvement_factors(
    df: pd.DataFrame,
    samples: int,
    kind: CellKind = CellKind.SWEEP,
    metric: str = IMPROVEMENT_METRIC,
) -> dict[str, Any]:
    """Mean position error K = 1 over K = 3, per outage duration, with paired-bootstrap 95 %
    intervals; ``"mean"``: the average over durations (paper: "an average factor of two").

    Returns ``{"by_duration": {"5": {"value", "ci95"}}, "mean": {"value", "ci95"},
    "short_minus_long": {"value", "ci95"}}`` (the last with two durations or more), or ``{}``
    when the campaign lacks K = 1 or K = 3.
    """
    single, triple = first_configuration(df, 1), first_configuration(df, 3)
    if single is None or triple is None:
        return {}
    pairs = _paired(df, kind, metric, single, triple)
    by: dict[str, dict[str, Any]] = {}
    values: list[float] = []
    boots: list[NDArray[np.float64]] = []
    for d, (x1, x3) in pairs.items():
        if x1.size == 0:
            continue
        idx = bootstrap_indices(x1.size, samples)
        boot = x1[idx].mean(axis=1) / x3[idx].mean(axis=1)
        values.append(float(x1.mean() / x3.mean()))
        by[f"{d:g}"] = {"value": values[-1], "ci95": _ci(boot)}
        boots.append(boot)
    if not by:
        return {}
    out: dict[str, Any] = {
        "by_duration": by,
        "mean": {"value": float(np.mean(values)), "ci95": _ci(np.mean(boots, axis=0))},
    }
    if len(by) > 1:  # the factor at the shortest outage minus that at the longest
        out["short_minus_long"] = {
            "value": values[0] - values[-1],
            "ci95": _ci(boots[0] - boots[-1]),
        }
    return out


def _max_bridged(
    durations: NDArray[np.float64], fractions: NDArray[np.float64], need: float
) -> NDArray[np.float64]:
    """Longest duration up to which every shorter sweep duration is bridged; ``fractions`` is
    ``(..., D)`` over ascending ``durations``; 0 when the shortest is not bridged."""
    count = np.cumprod(fractions >= need, axis=-1).sum(axis=-1)
    return np.where(count > 0, np.concatenate(([0.0], durations))[count], 0.0)


def max_bridged(
    df: pd.DataFrame, configuration: str, need: float, samples: int, column: str = "bridged"
) -> dict[str, Any]:
    """Longest sweep outage that at least a fraction ``need`` of the runs bridge (per-run bool
    ``column``), with its paired-bootstrap 95 % interval and the bridged fraction per duration."""
    g = df[(df["kind"] == CellKind.SWEEP.value) & (df["configuration"] == configuration)]
    table = g.pivot(index="outage_s", columns="run", values=column).sort_index()
    durations = table.index.to_numpy(float)
    b = table.to_numpy(dtype=bool)  # (D, R)
    frac = b.mean(axis=1)
    boot = b[:, bootstrap_indices(b.shape[1], samples)].mean(axis=2).T  # (samples, D)
    return {
        "value": float(_max_bridged(durations, frac, need)),
        "ci95": _ci(_max_bridged(durations, boot, need)),
        "bridged_fraction": {f"{d:g}": float(f) for d, f in zip(durations, frac, strict=True)},
    }


def bridged_by_configuration(df: pd.DataFrame, need: float, samples: int) -> dict[str, Any]:
    """:func:`max_bridged` of every configuration with sweep cells, for each criterion."""
    confs = df.loc[df["kind"] == CellKind.SWEEP.value, "configuration"].unique()
    return {
        crit: {str(c): max_bridged(df, c, need, samples, col) for c in confs}
        for crit, col in BRIDGED_COLUMNS.items()
    }


def integrity_during_outages(df: pd.DataFrame) -> dict[str, Any]:
    """Runs × sweep cells with a misleading coasting epoch (|err| > PL ≤ AL), Clopper–Pearson."""
    g = df[(df["kind"] == CellKind.SWEEP.value) & (df["coast_epochs"] > 0)]
    k, n = int((g["coast_mi_epochs"] > 0).sum()), len(g)
    return {
        "value": k / n if n else float("nan"),
        "ci95": list(clopper_pearson(k, n)) if n else [float("nan")] * 2,
        "runs": n,
        "runs_with_mi": k,
        "mi_epochs": int(g["coast_mi_epochs"].sum()),
        "hmi_epochs": int(g["coast_hmi_epochs"].sum()),
        "coast_epochs": int(g["coast_epochs"].sum()),
    }


def _within(value: float, ci: list[float]) -> bool:
    return bool(ci[0] <= value <= ci[1])


def _factor_claims(sweep: dict[str, Any], free: dict[str, Any]) -> list[dict[str, Any]]:
    out = []
    for label, f in (
        ("averaged over the outage durations (Fig. 5)", sweep),
        ("free-inertial, time mean of one long outage (Fig. 3)", free),
    ):
        if f:
            m = f["mean"]
            out.append(
                {
                    "claim": f"three IMUs reduce the INS/GBAS position error by about a factor of 2, {label}",
                    "paper": PAPER_FACTOR,
                    "measured": m["value"],
                    "ci95": m["ci95"],
                    "theory": math.sqrt(3.0),
                    "unit": "ratio K=1/K=3",
                    "agrees": _within(PAPER_FACTOR, m["ci95"]),
                }
            )
    return out


def _trend_claim(sweep: dict[str, Any]) -> list[dict[str, Any]]:
    """Section IV.A: "the most performance improvement ... for short-time GPS outages"."""
    if "short_minus_long" not in sweep:
        return []
    m, d = sweep["short_minus_long"], list(sweep["by_duration"])
    return [
        {
            "claim": f"the improvement is largest for short outages: factor at {d[0]} s minus factor "
            f"at {d[-1]} s is positive (Fig. 3, 5)",
            "paper": "> 0",
            "measured": m["value"],
            "ci95": m["ci95"],
            "theory": 0.0,  # √K at every duration for independent identical IMUs
            "unit": "ratio difference",
            "agrees": m["ci95"][0] > 0,
        }
    ]


def _bridged_claims(
    df: pd.DataFrame, bridged: dict[str, Any], need: float, order: list[str]
) -> list[dict[str, Any]]:
    out = []
    for crit in order:
        for k, paper_s in PAPER_BRIDGED_S.items():
            conf = first_configuration(df, k)
            if conf is None or conf not in bridged[crit]:
                continue
            m = bridged[crit][conf]
            who = "three IMUs bridge" if k == 3 else "one IMU bridges"
            out.append(
                {
                    "claim": f"{who} GBAS outages up to {paper_s:g} s with {BRIDGED_LABELS[crit]} "
                    f"throughout (in ≥ {need:.0%} of the runs)",
                    "paper": paper_s,
                    "measured": m["value"],
                    "ci95": m["ci95"],
                    "theory": None,
                    "unit": "s",
                    "agrees": m["value"] == paper_s,
                }
            )
    return out


def build_claims(
    df: pd.DataFrame, need: float, samples: int, criterion: str = "vertical"
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The claims table and the numbers behind it (``improvement_factor``, ``free_inertial``,
    ``max_bridged`` by criterion and configuration, ``integrity``). The bridged claims of
    ``criterion`` come first, then those of the other criterion."""
    sweep = improvement_factors(df, samples)
    free = improvement_factors(df, samples, CellKind.FREE_INERTIAL, FREE_INERTIAL_METRIC)
    bridged = bridged_by_configuration(df, need, samples)
    integrity = integrity_during_outages(df)
    order = [criterion, *(c for c in BRIDGED_COLUMNS if c != criterion)]
    claims = (
        _factor_claims(sweep, free)
        + _trend_claim(sweep)
        + _bridged_claims(df, bridged, need, order)
    )
    if integrity["runs"]:
        claims.append(
            {
                "claim": "integrity is kept during outages: no misleading information (|err| > PL ≤ AL)",
                "paper": 0.0,
                "measured": integrity["value"],
                "ci95": integrity["ci95"],
                "theory": None,
                "unit": "fraction of runs × outages with MI",
                "agrees": integrity["runs_with_mi"] == 0,
            }
        )
    details = {
        "improvement_factor": sweep,
        "free_inertial": free,
        "max_bridged": bridged,
        "integrity": integrity,
    }
    return claims, details
