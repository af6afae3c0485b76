"""The flight figure: vertical profile and ground track against the FAS path."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from cosim import approach  # noqa: E402
from cosim import io as cio  # noqa: E402
from cosim.flight.truth import TruthBlock  # noqa: E402


def plot_profile(truth: TruthBlock, fas: approach.Fas, path: Path) -> Path:
    """Write a PNG of the approach against the FAS and return ``path`` (written atomically).

    Top: height above the LTP against the distance to go, with the glide path (through the
    GPIP at the GPA), the one-dot band (0.35°) and the TCH. Middle and bottom: the vertical and
    lateral deviations in dots (vertical: 0.35° about the GPIP; lateral: a quarter of the course
    width at the threshold, splayed from the GARP) up to the threshold, with the metres of one
    dot at the threshold in the legend.
    """
    d_km = truth.dist_to_ltp_m / 1000.0
    dev = approach.deviations(fas, truth.lat_rad, truth.lon_rad, truth.h_m)
    path_h = truth.h_above_ltp_m - dev.vert_dev_m
    before = truth.dist_to_ltp_m > 0.0
    fig, (ax_p, ax_v, ax_l) = plt.subplots(
        3, 1, figsize=(9, 9), sharex=True, gridspec_kw={"height_ratios": [2, 1, 1]}
    )
    ax_p.fill_between(
        d_km, path_h - dev.vert_dot_m, path_h + dev.vert_dot_m, color="0.9", label="±1 dot (0.35°)"
    )
    ax_p.plot(d_km, path_h, "k--", lw=1, label=f"glide path {np.degrees(fas.gpa_rad):.2f}°")
    ax_p.plot(d_km, truth.h_above_ltp_m, "C0", lw=1.2, label="flown (truth)")
    ax_p.axhline(fas.tch_m, color="C3", lw=0.8, ls=":", label=f"TCH {fas.tch_m:g} m")
    ax_p.set_ylabel("height above LTP [m]")
    ax_p.legend(loc="upper left")
    at_thr = approach.deviations(fas, *approach.path_point(fas, 0.0))
    for ax, dev_m, dot_m, what in (
        (
            ax_v,
            dev.vert_dev_m,
            dev.vert_dot_m,
            f"vertical, above +; 1 dot = {float(at_thr.vert_dot_m):.2f} m at the threshold",
        ),
        (
            ax_l,
            dev.xtrack_dev_m,
            dev.xtrack_dot_m,
            f"lateral, right +; 1 dot = {float(at_thr.xtrack_dot_m):.2f} m at the threshold",
        ),
    ):
        dots = np.where(before, dev_m / np.where(before, dot_m, 1.0), np.nan)
        ax.axhspan(-1.0, 1.0, color="0.9")
        ax.axhline(0.0, color="k", lw=1, ls="--")
        ax.plot(d_km, dots, "C0", lw=1.0, label=what)
        ax.set_ylim(-1.5, 1.5)
        ax.set_ylabel("deviation [dot]")
        ax.legend(loc="upper left")
    ax_l.set_xlabel("distance to the LTP [km]")
    ax_l.invert_xaxis()
    fig.suptitle("Approach: vertical profile and deviations against the FAS")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    cio.write_bytes_atomic(Path(path), buf.getvalue())
    return Path(path)
