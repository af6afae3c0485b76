"""Scoring protection levels against the truth: Stanford-diagram classes of each epoch, their
counts, the GBAS outages an integrity monitor bridged, and the Stanford diagram itself.

Pure functions over arrays of any shape (runs × epochs in the loop's series). Errors are
estimate − truth [m]; PL and AL in metres.
References: Walter & Enge et al. (2000) for the Stanford diagram; RTCA DO-253 / Annex 10 App. B
3.6.5.5 (alert limits).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


class IntegrityClass(IntEnum):
    """Stanford-diagram class of an epoch (exclusive; worst first: UNAVAILABLE, HAZARDOUS, ...)."""

    NOMINAL = 0  # PL ≤ AL and |err| ≤ PL
    MISLEADING = 1  # PL ≤ AL and PL < |err| ≤ AL  (misleading information, MI)
    HAZARDOUS = 2  # PL ≤ AL and |err| > AL        (hazardously misleading information, HMI)
    UNAVAILABLE = 3  # PL > AL (or PL not finite): the operation is not permitted


@dataclass(frozen=True)
class ScoreCounts:
    """Epoch counts of each class; ``mi_epochs`` counts all misleading epochs (MI + HMI)."""

    epochs: int
    nominal: int
    misleading: int
    hazardous: int
    unavailable: int

    @property
    def mi_epochs(self) -> int:
        """Epochs with |err| > PL ≤ AL (misleading, hazardous or not)."""
        return self.misleading + self.hazardous

    @property
    def availability(self) -> float:
        """Fraction of epochs with PL ≤ AL."""
        return 1.0 - self.unavailable / self.epochs if self.epochs else float("nan")


@dataclass(frozen=True)
class IntegrityScores:
    """Per-epoch codes (int8 :class:`IntegrityClass`, input shape) and their counts."""

    code: NDArray[np.int8]
    vert_code: NDArray[np.int8]
    lat_code: NDArray[np.int8]
    counts: ScoreCounts


def classify_epochs(err_m: ArrayLike, pl_m: ArrayLike, al_m: ArrayLike) -> NDArray[np.int8]:
    """One axis: :class:`IntegrityClass` codes of ``|err|`` against PL and AL (broadcast)."""
    e = np.abs(np.asarray(err_m, dtype=np.float64))
    pl = np.asarray(pl_m, dtype=np.float64)
    al = np.asarray(al_m, dtype=np.float64)
    avail = pl <= al  # NaN / inf PL: unavailable
    code = np.where(
        e > al, IntegrityClass.HAZARDOUS, np.where(e > pl, IntegrityClass.MISLEADING, 0)
    )
    return np.where(avail, code, IntegrityClass.UNAVAILABLE).astype(np.int8)


def count_scores(code: ArrayLike) -> ScoreCounts:
    """Counts of each :class:`IntegrityClass` in ``code``."""
    c = np.bincount(np.asarray(code, dtype=np.int64).ravel(), minlength=len(IntegrityClass))
    return ScoreCounts(int(c.sum()), *(int(x) for x in c[: len(IntegrityClass)]))


def score_epochs(
    err_vert_m: ArrayLike,
    err_xtrack_m: ArrayLike,
    vpl_m: ArrayLike,
    lpl_m: ArrayLike,
    val_m: ArrayLike,
    lal_m: ArrayLike,
) -> IntegrityScores:
    """Score epochs against the truth, vertical and lateral together (arrays broadcast).

    An epoch is UNAVAILABLE when either PL exceeds its AL; otherwise it takes the worse of the
    two axes' classes. Errors are estimate − truth [m] (vertical: down or up, the sign is unused).
    """
    v = classify_epochs(err_vert_m, vpl_m, val_m)
    lat = classify_epochs(err_xtrack_m, lpl_m, lal_m)
    unavailable = (v == IntegrityClass.UNAVAILABLE) | (lat == IntegrityClass.UNAVAILABLE)
    code = np.where(unavailable, IntegrityClass.UNAVAILABLE, np.maximum(v, lat)).astype(np.int8)
    return IntegrityScores(code=code, vert_code=v, lat_code=lat, counts=count_scores(code))


@dataclass(frozen=True)
class OutageReport:
    """One GBAS outage of one run: start [s], duration [s] (to the next fix), whether PL ≤ AL
    held throughout (bridged), and the time from its start to the first alert [s] (NaN if none)."""

    run: int
    start_s: float
    duration_s: float
    bridged: bool
    time_to_alert_s: float


def outage_reports(
    t_s: ArrayLike,
    gbas_available: ArrayLike,
    vpl_m: ArrayLike,
    val_m: ArrayLike,
    lpl_m: ArrayLike | None = None,
    lal_m: ArrayLike | None = None,
    min_duration_s: float = 0.0,
) -> list[OutageReport]:
    """Every maximal run of no-fix epochs, per run.

    Parameters
    ----------
    t_s : (T,) epoch times [s]. gbas_available : (R, T) or (T,) bool.
    vpl_m, val_m (and optionally lpl_m, lal_m) : broadcastable to (R, T) [m].
    min_duration_s : outages shorter than this (e.g. the gap between 2 Hz fixes) are skipped.
    """
    t = np.asarray(t_s, dtype=np.float64)
    avail = np.atleast_2d(np.asarray(gbas_available, dtype=bool))
    alert = ~(np.broadcast_to(vpl_m, avail.shape) <= np.broadcast_to(val_m, avail.shape))
    if lpl_m is not None and lal_m is not None:
        alert |= ~(np.broadcast_to(lpl_m, avail.shape) <= np.broadcast_to(lal_m, avail.shape))
    dt_end = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    out = []
    for run in range(avail.shape[0]):
        edges = np.diff(np.concatenate(([0], (~avail[run]).astype(np.int8), [0])))
        for i0, i1 in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True):
            end_s = t[i1] if i1 < t.size else t[-1] + dt_end
            dur = float(end_s - t[i0])
            if dur < min_duration_s:
                continue
            hits = np.flatnonzero(alert[run, i0:i1])
            tta = float(t[i0 + hits[0]] - t[i0]) if hits.size else float("nan")
            out.append(OutageReport(run, float(t[i0]), dur, not hits.size, tta))
    return out


# --- Stanford diagram ----------------------------------------------------------------------------


@dataclass(frozen=True)
class StanfordHistogram:
    """2-D histogram ``counts (n_pl, n_err)`` of epochs over PL (x) and |error| (y).

    With ``normalised`` both axes are divided by the epoch's AL (the AL lines are then at 1).
    Values beyond the last edge are counted in the last bin, so ``counts.sum()`` is the epochs.
    """

    counts: NDArray[np.int64]
    pl_edges: Array
    err_edges: Array
    normalised: bool


def stanford_histogram(
    err_m: ArrayLike,
    pl_m: ArrayLike,
    al_m: ArrayLike | None = None,
    bins: int = 100,
    max_value: float | None = None,
) -> StanfordHistogram:
    """Stanford-diagram data of one axis (arrays broadcast; NaN epochs dropped).

    ``max_value`` is the upper edge of both axes (default 2 normalised, else 2·max AL or the
    data's 99.9th percentile).
    """
    e = np.abs(np.asarray(err_m, dtype=np.float64))
    pl = np.asarray(pl_m, dtype=np.float64)
    if al_m is not None:
        al = np.asarray(al_m, dtype=np.float64)
        e, pl = e / al, pl / al
    e, pl = np.broadcast_arrays(e, pl)
    ok = ~np.isnan(e) & ~np.isnan(pl)
    e, pl = e[ok], pl[ok]
    if max_value is None:
        finite = np.concatenate((e, pl[np.isfinite(pl)]))
        data_top = float(np.percentile(finite, 99.9)) * 1.05 if finite.size else 0.0
        max_value = 2.0 if al_m is not None else (data_top or 1.0)
    edges = np.linspace(0.0, max_value, bins + 1)
    top = np.nextafter(max_value, 0.0)
    counts, _, _ = np.histogram2d(np.minimum(pl, top), np.minimum(e, top), bins=[edges, edges])
    return StanfordHistogram(counts.astype(np.int64), edges, edges.copy(), al_m is not None)


def plot_stanford(hist: StanfordHistogram, path: str | Path, title: str = "") -> Path:
    """Draw the Stanford diagram (log colour of epoch counts, the PL = |err| diagonal and the AL
    lines when normalised) to a PNG at ``path``; returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    fig, ax = plt.subplots(figsize=(6.0, 5.0))
    masked = np.ma.masked_equal(hist.counts.T, 0)
    if masked.count():
        mesh = ax.pcolormesh(hist.pl_edges, hist.err_edges, masked, norm=LogNorm(), cmap="viridis")
        fig.colorbar(mesh, ax=ax, label="epochs")
    top = hist.pl_edges[-1]
    ax.plot([0, top], [0, top], "k-", lw=1)
    unit = " / AL" if hist.normalised else " [m]"
    if hist.normalised:
        ax.axvline(1.0, color="r", lw=1)
        ax.axhline(1.0, color="r", lw=1)
        for x, y, text in (
            (0.5, 0.1, "nominal"),
            (0.3, 0.65, "MI"),
            (0.5, 1.5, "HMI"),
            (1.5, 0.5, "unavailable"),
        ):
            ax.text(x, y, text, ha="center")
    ax.set(
        xlabel="protection level" + unit,
        ylabel="|error|" + unit,
        title=title,
        xlim=(0, top),
        ylim=(0, hist.err_edges[-1]),
    )
    out = Path(path)
    fig.savefig(out, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return out
