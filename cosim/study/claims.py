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


def _ratio_of_means(x1: NDArray[np.float64], x3: NDArray[np.float64]) -> float:
    return float(x1.mean() / x3.mean())


def _mean_of_ratios(x1: NDArray[np.float64], x3: NDArray[np.float64]) -> float:
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(np.mean(x1 / x3))


STATISTICS = {
    # mean error K = 1 over mean error K = 3 (the abstract's "reduced by a factor of two")
    "ratio_of_means": "ratio of the mean errors",
    # run by run K = 1 over K = 3, then averaged: ≈ 2 for a true √3 scaling of a 3-D error
    # (Jensen: E[X/Y] > E[X]/E[Y]); possibly what the paper's Fig. 3 and 5 plotted
    "mean_of_ratios": "mean of the per-run ratios",
}


def improvement_factors(
    df: pd.DataFrame,
    samples: int,
    kind: CellKind = CellKind.SWEEP,
    metric: str = IMPROVEMENT_METRIC,
    statistic: str = "ratio_of_means",
) -> dict[str, Any]:
    """K = 1 over K = 3 position error per outage duration, with paired-bootstrap 95 %
    intervals; ``"mean"``: the average over durations (paper: "an average factor of two").

    ``statistic`` is ``"ratio_of_means"`` (mean error K = 1 / mean error K = 3) or
    ``"mean_of_ratios"`` (the mean over runs of each run's K = 1 / K = 3 ratio; the runs are
    paired, common random numbers). Both are bootstrapped over the same resampled runs.

    Returns ``{"by_duration": {"5": {"value", "ci95"}}, "mean": {"value", "ci95"},
    "short_minus_long": {"value", "ci95"}}`` (the last with two durations or more), or ``{}``
    when the campaign lacks K = 1 or K = 3.
    """
    if statistic not in STATISTICS:
        raise ValueError(f"statistic {statistic!r}: allowed {', '.join(STATISTICS)}")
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
        if statistic == "ratio_of_means":
            values.append(_ratio_of_means(x1, x3))
            boot = x1[idx].mean(axis=1) / x3[idx].mean(axis=1)
        else:
            values.append(_mean_of_ratios(x1, x3))
            with np.errstate(divide="ignore", invalid="ignore"):
                boot = (x1 / x3)[idx].mean(axis=1)
        by[f"{d:g}"] = {"value": values[-1], "ci95": _ci(boot)}
        boots.append(boot)
    if not by:
        return {}
    out: dict[str, Any] = {
        "statistic": statistic,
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


# the protection-level methods every chunk records (``cosim.nav.integrity.PL_METHODS``), with
# the labels of the claims table; a campaign's chosen one is also the plain ``coast_mi_epochs``
PL_METHOD_LABELS = {
    "ekf": "the navigator's covariance (method ekf)",
    "analytic_paper": "the paper's eq. (5) PL with its literal seed (Fig. 1: b1 σ 1e-3 m/s², v0 = 0)",
    "analytic_ekf": "the paper's eq. (5) PL seeded from the navigator's covariance at the last fix",
}


def integrity_during_outages(df: pd.DataFrame, method: str | None = None) -> dict[str, Any]:
    """Runs × sweep cells with a misleading coasting epoch (|err| > PL ≤ AL), Clopper–Pearson;
    ``method`` one of :data:`PL_METHOD_LABELS` (None: the campaign's chosen method). Also the
    misleading epochs of the whole approach (``mi_epochs_all``). Returns ``{}`` when the table
    lacks that method's columns."""
    sfx = "" if method is None else f"_{method}"
    cols = [f"coast_mi_epochs{sfx}", f"coast_hmi_epochs{sfx}"]
    if not set(cols) <= set(df.columns):
        return {}
    g = df[(df["kind"] == CellKind.SWEEP.value) & (df["coast_epochs"] > 0)]
    k, n = int((g[cols[0]] > 0).sum()), len(g)
    every = f"mi_epochs{sfx}"
    return {
        "value": k / n if n else float("nan"),
        "ci95": list(clopper_pearson(k, n)) if n else [float("nan")] * 2,
        "runs": n,
        "runs_with_mi": k,
        "mi_epochs": int(g[cols[0]].sum()),
        "hmi_epochs": int(g[cols[1]].sum()),
        "coast_epochs": int(g["coast_epochs"].sum()),
        "mi_epochs_all": int(df[every].sum()) if every in df.columns else None,
    }


def _within(value: float, ci: list[float]) -> bool:
    return bool(ci[0] <= value <= ci[1])


def _claim(cid: str, text: str, paper: Any, m: dict[str, Any], unit: str, agrees: bool,
           theory: float | None = None, **extra: Any) -> dict[str, Any]:  # fmt: skip
    return {
        "id": cid,
        "claim": text,
        "paper": paper,
        "measured": m["value"],
        "ci95": m["ci95"],
        "theory": theory,
        "unit": unit,
        "agrees": bool(agrees),
        **extra,
    }


def _factor_claims(factors: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    for where, label in (
        ("sweep", "averaged over the outage durations (Fig. 5)"),
        ("free", "free-inertial, time mean of one long outage (Fig. 3)"),
    ):
        for stat, name in STATISTICS.items():
            f = factors.get(f"{where}_{stat}", {})
            if f:
                out.append(
                    _claim(
                        f"factor-{where}-{stat.replace('_', '-')}",
                        f"three IMUs reduce the INS/GBAS position error by about a factor of 2, "
                        f"{label}, {name}",
                        PAPER_FACTOR,
                        f["mean"],
                        "ratio K=1/K=3",
                        _within(PAPER_FACTOR, f["mean"]["ci95"]),
                        math.sqrt(3.0) if stat == "ratio_of_means" else None,
                    )
                )
    return out


def _trend_claim(sweep: dict[str, Any]) -> list[dict[str, Any]]:
    """Section IV.A: "the most performance improvement ... for short-time GPS outages"."""
    if "short_minus_long" not in sweep:
        return []
    m, d = sweep["short_minus_long"], list(sweep["by_duration"])
    return [
        _claim(
            "trend",
            f"the improvement is largest for short outages: factor at {d[0]} s minus factor "
            f"at {d[-1]} s is positive (Fig. 3, 5)",
            "> 0",
            m,
            "ratio difference",
            m["ci95"][0] > 0,
            0.0,  # √K at every duration for independent identical IMUs
        )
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
                _claim(
                    f"bridged-{crit}-k{k}",
                    f"{who} GBAS outages up to {paper_s:g} s with {BRIDGED_LABELS[crit]} "
                    f"throughout (in ≥ {need:.0%} of the runs)",
                    paper_s,
                    m,
                    "s",
                    m["value"] == paper_s,
                )
            )
    return out


def _integrity_claims(integrity: dict[str, Any]) -> list[dict[str, Any]]:
    out = []
    for key, m in integrity.items():
        if not m or not m["runs"]:
            continue
        how = "" if key == "chosen" else f", PL from {PL_METHOD_LABELS[key]}"
        out.append(
            _claim(
                "integrity" if key == "chosen" else f"integrity-{key.replace('_', '-')}",
                f"integrity is kept during outages: no misleading information (|err| > PL ≤ AL)"
                f"{how}",
                0.0,
                m,
                "fraction of runs × outages with MI",
                m["runs_with_mi"] == 0,
                mi_epochs=m["mi_epochs"],
                hmi_epochs=m["hmi_epochs"],
                mi_epochs_all=m["mi_epochs_all"],
            )
        )
    return out


def build_claims(
    df: pd.DataFrame, need: float, samples: int, criterion: str = "vertical"
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The claims table and the numbers behind it (``improvement_factor`` and
    ``improvement_factor_mean_of_ratios``, ``free_inertial`` (+ ``_mean_of_ratios``),
    ``max_bridged`` by criterion and configuration, ``integrity`` by PL method). The bridged
    claims of ``criterion`` come first, then those of the other criterion. Every claim has a
    stable ``id`` (the rows of :func:`explain_claims`)."""
    factors = {
        f"{where}_{stat}": improvement_factors(df, samples, kind, metric, stat)
        for where, kind, metric in (
            ("sweep", CellKind.SWEEP, IMPROVEMENT_METRIC),
            ("free", CellKind.FREE_INERTIAL, FREE_INERTIAL_METRIC),
        )
        for stat in STATISTICS
    }
    bridged = bridged_by_configuration(df, need, samples)
    integrity = {"chosen": integrity_during_outages(df)} | {
        m: integrity_during_outages(df, m) for m in PL_METHOD_LABELS
    }
    order = [criterion, *(c for c in BRIDGED_COLUMNS if c != criterion)]
    claims = (
        _factor_claims(factors)
        + _trend_claim(factors["sweep_ratio_of_means"])
        + _bridged_claims(df, bridged, need, order)
        + _integrity_claims(integrity)
    )
    details = {
        "improvement_factor": factors["sweep_ratio_of_means"],
        "improvement_factor_mean_of_ratios": factors["sweep_mean_of_ratios"],
        "free_inertial": factors["free_ratio_of_means"],
        "free_inertial_mean_of_ratios": factors["free_mean_of_ratios"],
        "max_bridged": bridged,
        "integrity": integrity["chosen"],
        "integrity_by_method": {k: v for k, v in integrity.items() if k != "chosen"},
    }
    return claims, details


def explain_claims(
    tables: dict[str, pd.DataFrame],
    need: float,
    samples: int,
    criterion: str = "vertical",
    baseline: str = "baseline",
) -> list[dict[str, Any]]:
    """ "Why the paper's number differs": one row per claim of the baseline, with the value and
    95 % interval of the same claim under every variant of the campaign (its counterfactuals,
    measured in the same campaign run with common random numbers).

    ``tables`` maps a variant name to its rows of ``campaign.parquet``. Each row: ``id, claim,
    paper, unit, values: {variant: {"measured", "ci95", "agrees"}}`` and ``closest``: the variant
    whose value is nearest the paper's (numeric claims; None when no variant agrees better than
    the baseline).
    """
    per = {v: build_claims(t, need, samples, criterion)[0] for v, t in tables.items()}
    rows = []
    for c in per[baseline]:
        values = {}
        for v, cl in per.items():
            hit = next((x for x in cl if x["id"] == c["id"]), None)
            if hit is not None:
                values[v] = {k: hit[k] for k in ("measured", "ci95", "agrees")}
        rows.append(
            {
                "id": c["id"],
                "claim": c["claim"],
                "paper": c["paper"],
                "unit": c["unit"],
                "values": values,
                "closest": _closest(c["paper"], values, baseline),
            }
        )
    return rows


def _closest(paper: Any, values: dict[str, dict[str, Any]], baseline: str) -> str | None:
    """The variant that agrees with the paper, else the one nearest its number (None: the
    baseline itself, or a claim without a number)."""
    agree = [v for v, x in values.items() if x["agrees"] and v != baseline]
    if agree and not values[baseline]["agrees"]:
        return agree[0]
    if not isinstance(paper, int | float):
        return None
    dist = {
        v: abs(float(x["measured"]) - float(paper))
        for v, x in values.items()
        if x["measured"] is not None and np.isfinite(x["measured"])
    }
    best = min(dist, key=lambda v: dist[v]) if dist else None
    return None if best in (None, baseline) else best
