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
    """Write a PNG: height above the LTP and cross-track offset against the distance to go.

    The glide path (through the GPIP at the GPA) and the one-dot limits (0.35° vertical; a quarter
    of the course width at the threshold, splayed from the GARP) are drawn around the flown path.
    The file is written atomically; returns ``path``.
    """
    d_km = truth.dist_to_ltp_m / 1000.0
    dev = approach.deviations(fas, truth.lat_rad, truth.lon_rad, truth.h_m)
    path_h = truth.h_above_ltp_m - dev.vert_dev_m
    fig, (ax_v, ax_l) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    ax_v.fill_between(d_km, path_h - dev.vert_dot_m, path_h + dev.vert_dot_m, color="0.9",
                      label="±1 dot (0.35°)")  # fmt: skip
    ax_v.plot(d_km, path_h, "k--", lw=1, label=f"glide path {np.degrees(fas.gpa_rad):.2f}°")
    ax_v.plot(d_km, truth.h_above_ltp_m, "C0", lw=1.2, label="flown (truth)")
    ax_v.axhline(fas.tch_m, color="C3", lw=0.8, ls=":", label=f"TCH {fas.tch_m:g} m")
    ax_v.set_ylabel("height above LTP [m]")
    ax_v.legend(loc="upper left")
    ax_l.fill_between(d_km, -dev.lat_dot_m, dev.lat_dot_m, color="0.9", label="±1 dot")
    ax_l.plot(d_km, np.zeros_like(d_km), "k--", lw=1, label="FAS course")
    ax_l.plot(d_km, truth.lat_dev_m, "C0", lw=1.2, label="flown, right of course +")
    ax_l.set_ylabel("cross track [m]")
    ax_l.set_xlabel("distance to the LTP [km]")
    ax_l.invert_xaxis()
    ax_l.legend(loc="upper left")
    fig.suptitle("Approach: vertical profile and ground track against the FAS")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    cio.write_bytes_atomic(Path(path), buf.getvalue())
    return Path(path)
