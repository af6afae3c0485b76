"""GBAS threats as per-satellite pseudorange errors: ranging faults, ionospheric fronts, and
reference-receiver faults (the scenario's ``[[gbas.threats]]``, :mod:`cosim.scenario_threats`).

Every threat becomes an error in each satellite's corrected pseudorange, ``(T, N)`` m, or in one
reference receiver's corrections, ``(T, N, M)`` m, *before* the weighted projection S: the GBAS
emulator projects it with the same S as the nominal errors, so the fix error, the broadcast σ's
and the protection levels (through the B-values for a receiver fault) stay one consistent
solution. The ground station's own monitors (signal quality, code–carrier divergence, B-value
and MQM tests) are not modelled: a threat is flown exactly as the scenario states it.

Ionospheric front (the spatially linear semi-infinite wedge of the GBAS ionospheric anomaly
threat model; parameter ranges in ``docs/gbas-threats.md``):

- each receiver's line of sight pierces the thin shell at ``h_I = 350 km`` above a spherical
  earth of radius ``R_e = 6378.1363 km`` (Annex 10 App. B 3.6.5.5.1.1). Seen from a receiver at
  height h with elevation θ and azimuth A the pierce point is at the earth-central angle
  ``ψ = π/2 − θ − asin((R_e + h)·cosθ/(R_e + h_I))`` along A (the ionospheric pierce point of
  RTCA DO-229 App. A, with the receiver's height kept: 1 km of height moves a 5° pierce point by
  about 2.9 km);
- pierce points are placed in the local plane of the GBAS reference point by their ground
  projections, ``north = R_e·Δφ``, ``east = R_e·cosφ_ref·Δλ``; the front coordinate is
  ``u = north·cosβ + east·sinβ`` for a front moving towards β (clockwise from north);
- the vertical delay rises linearly with the depth behind the leading edge,
  ``I_v = g·clip(u_edge(t) − u, 0, w)`` with ``u_edge(t) = u_edge0 + v·(t − t_start)``; the slant
  delay is ``min(F_pp(θ)·I_v, cap)`` with the obliquity ``F_pp`` of App. B 3.6.5.5.1.1 and the
  threat model's cap on the differential delay;
- the aircraft's error is ``slant(air pierce point) − slant(ground pierce point)`` of the same
  satellite (the ground station measures the front at its own pierce point and broadcasts it as
  a correction), optionally through the 100 s carrier-smoothing filter of both receivers, under
  which an ionospheric delay enters the code with + and the carrier with − (code–carrier
  divergence: a delay growing at İ leaves the smoothed range short by ``2τ·İ`` in steady state).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosim.errors import InputError
from cosim.sensors.constellation import elevation_azimuth
from cosim.sensors.do253 import IONO_EARTH_RADIUS_M, IONO_SHELL_HEIGHT_M, iono_obliquity

Array = NDArray[np.float64]


# --- when: starts by time, height or distance, optional ends -----------------------------------


def start_time_s(
    spec: Any, where: str, t_s: Array, dist_to_ltp_m: ArrayLike, h_above_ltp_m: ArrayLike
) -> float:
    """The start of a scheduled event (outage, threat) with ``start_s``, ``at_height_m`` (the first
    epoch at or below that height above the LTP) or ``at_distance_m`` (at or within that distance
    to go); ``where`` names it in errors (``gbas.outages[0]``).

    Raises
    ------
    InputError
        A height or distance the flight never reaches, or one it is already below at its start
        (the event would silently start at t = 0).
    """
    if spec.start_s is not None:
        return float(spec.start_s)
    key, value, series = (
        ("at_height_m", spec.at_height_m, np.asarray(h_above_ltp_m))
        if spec.at_height_m is not None
        else ("at_distance_m", spec.at_distance_m, np.asarray(dist_to_ltp_m))
    )
    hit = np.flatnonzero(series <= value)
    if hit.size == 0 or (hit[0] == 0 and series[0] < value):
        raise InputError(
            f"{where}.{key} = {value:g}: "
            + ("never reached" if hit.size == 0 else "beyond where the approach starts")
            + f"; the flight spans {series.min():.1f}–{series.max():.1f} m"
        )
    return float(t_s[hit[0]])


def threat_window_s(
    spec: Any, where: str, t_s: Array, dist_to_ltp_m: ArrayLike, h_above_ltp_m: ArrayLike
) -> tuple[float, float]:
    """``(start, end)`` of a threat, s; ``end = inf`` when it has no ``end_s`` / ``duration_s``."""
    t0 = start_time_s(spec, where, t_s, dist_to_ltp_m, h_above_ltp_m)
    if spec.end_s is not None:
        if spec.end_s <= t0:
            raise InputError(
                f"{where}.end_s = {spec.end_s:g}: ends before the threat starts (at {t0:g} s)"
            )
        return t0, float(spec.end_s)
    return t0, t0 + spec.duration_s if spec.duration_s is not None else np.inf


def select_satellite(
    choice: int | str, where: str, prn: NDArray[np.int64], el_rad: Array, used: NDArray[np.bool_]
) -> int:
    """The column of the satellite a threat acts on, chosen at its first epoch.

    Parameters
    ----------
    choice : a PRN, ``"lowest-elevation"`` or ``"highest-elevation"``.
    where : the threat's field path for errors.
    prn : ``(N,)`` PRNs of the columns.
    el_rad, used : ``(N,)`` elevation and "in the solution" at the threat's first epoch.

    Raises
    ------
    InputError
        A PRN that is not in the solution then.
    """
    in_view = np.flatnonzero(used)
    if isinstance(choice, str):
        if in_view.size == 0:
            raise InputError(f"{where}.satellite = {choice!r}: no satellite in view at its start")
        pick = np.argmin if choice == "lowest-elevation" else np.argmax
        return int(in_view[pick(el_rad[in_view])])
    hit = np.flatnonzero(prn == choice)
    if hit.size == 0 or not used[hit[0]]:
        shown = ", ".join(str(p) for p in sorted(prn[in_view]))
        raise InputError(
            f"{where}.satellite = {choice}: PRN {choice} is not in view at the threat's start "
            f"(in view: {shown})"
        )
    return int(hit[0])


# --- the ionospheric front ----------------------------------------------------------------------


def pierce_points(
    lat_rad: ArrayLike, lon_rad: ArrayLike, h_m: ArrayLike, el_rad: ArrayLike, az_rad: ArrayLike
) -> tuple[Array, Array]:
    """Ionospheric pierce points on the 350 km thin shell, ``(lat_pp_rad, lon_pp_rad)``.

    Parameters
    ----------
    lat_rad, lon_rad, h_m : receiver position (broadcast against the satellites' axis).
    el_rad, az_rad : elevation and azimuth (clockwise from north) of each line of sight.

    ``ψ = π/2 − θ − asin((R_e + h)·cosθ/(R_e + h_I))``; ``φ_pp = asin(sinφ·cosψ + cosφ·sinψ·cosA)``;
    ``λ_pp = λ + asin(sinψ·sinA / cosφ_pp)`` (spherical earth; valid below ~80° latitude).
    """
    lat, lon, h = (np.asarray(x, dtype=np.float64) for x in (lat_rad, lon_rad, h_m))
    el, az = np.asarray(el_rad, dtype=np.float64), np.asarray(az_rad, dtype=np.float64)
    ratio = (IONO_EARTH_RADIUS_M + h) / (IONO_EARTH_RADIUS_M + IONO_SHELL_HEIGHT_M)
    psi = np.pi / 2 - el - np.arcsin(ratio * np.cos(el))
    lat_pp = np.arcsin(np.sin(lat) * np.cos(psi) + np.cos(lat) * np.sin(psi) * np.cos(az))
    lon_pp = lon + np.arcsin(np.sin(psi) * np.sin(az) / np.cos(lat_pp))
    return lat_pp, lon_pp


def front_coordinate_m(
    lat_pp_rad: ArrayLike,
    lon_pp_rad: ArrayLike,
    ref_lat_rad: float,
    ref_lon_rad: float,
    direction_rad: float,
) -> Array:
    """Distance of pierce points along the front's direction of motion, m.

    The ground projection of each pierce point in the local plane of the reference point
    (``north = R_e·Δφ``, ``east = R_e·cosφ_ref·Δλ``), dotted with ``(cosβ, sinβ)``.
    """
    north = IONO_EARTH_RADIUS_M * (np.asarray(lat_pp_rad) - ref_lat_rad)
    dlon = np.angle(np.exp(1j * (np.asarray(lon_pp_rad) - ref_lon_rad)))  # wrapped to ±π
    east = IONO_EARTH_RADIUS_M * np.cos(ref_lat_rad) * dlon
    return north * np.cos(direction_rad) + east * np.sin(direction_rad)


def front_slant_delay_m(
    u_m: ArrayLike,
    edge_m: ArrayLike,
    gradient_mpm: float,
    width_m: float,
    obliquity: ArrayLike,
    cap_m: float,
) -> Array:
    """Slant delay of the front at front coordinates ``u_m``, m.

    ``min(F_pp·g·clip(edge − u, 0, w), cap)``: zero ahead of the leading edge, rising over the
    width behind it, a plateau (``g·w``) beyond, capped.
    """
    depth = np.clip(np.asarray(edge_m) - np.asarray(u_m), 0.0, width_m)
    return np.minimum(np.asarray(obliquity) * gradient_mpm * depth, cap_m)


@dataclass(frozen=True)
class Receiver:
    """A receiver's lines of sight at T epochs to N satellites (the aircraft or the ground).

    ``lat_rad, lon_rad, h_m (T,)`` its position; ``el_rad, az_rad (T, N)`` (az clockwise from
    north).
    """

    lat_rad: Array
    lon_rad: Array
    h_m: Array
    el_rad: Array
    az_rad: Array


def iono_front_differential_m(
    front: Any,
    t_s: Array,
    start_s: float,
    k_start: int,
    sat: int,
    air: Receiver,
    ground: Receiver,
    ref_lat_rad: float,
    ref_lon_rad: float,
) -> Array:
    """Raw differential slant delay ``I_air − I_ground`` of every satellite, ``(T, N)`` m.

    ``front`` is an :class:`cosim.scenario_threats.IonoFrontThreat`; its leading edge starts
    ``edge_offset_m`` beyond the aircraft's pierce point of column ``sat`` at epoch ``k_start``
    and moves at ``front_speed_mps``. Zero before ``start_s``.
    """
    beta = np.deg2rad(front.front_direction_deg)
    g_mpm, w_m = front.gradient_mm_per_km * 1e-6, front.width_km * 1e3

    def coordinate(rx: Receiver) -> Array:
        lat_pp, lon_pp = pierce_points(
            rx.lat_rad[:, None], rx.lon_rad[:, None], rx.h_m[:, None], rx.el_rad, rx.az_rad
        )
        return front_coordinate_m(lat_pp, lon_pp, ref_lat_rad, ref_lon_rad, beta)

    u_air, u_gnd = coordinate(air), coordinate(ground)
    edge = u_air[k_start, sat] + front.edge_offset_m + front.front_speed_mps * (t_s - start_s)
    delay = {}
    for name, u, rx in (("air", u_air, air), ("gnd", u_gnd, ground)):
        F = iono_obliquity(np.clip(rx.el_rad, 0.0, np.pi / 2))
        delay[name] = front_slant_delay_m(u, edge[:, None], g_mpm, w_m, F, front.delay_cap_m)
    return np.where((t_s >= start_s)[:, None], delay["air"] - delay["gnd"], 0.0)


def smoothed_divergence_m(
    delta_m: ArrayLike, t_s: ArrayLike, tau_s: float, restart: ArrayLike
) -> Array:
    """An ionospheric delay through the carrier-smoothing filter, ``(T, N)`` m.

    ``y_k = α·I_k + (1 − α)·(y_{k−1} − (I_k − I_{k−1}))`` with ``α = Δt_k/τ`` (App. B 3.6.5.1 with
    the delay on the code as +I and on the carrier as −I); ``y = I`` where ``restart`` (a
    satellite entering, the filter starting on the code). For ``I = a·t`` the steady state is
    ``I − 2a·(τ − Δt)``.
    """
    d = np.asarray(delta_m, dtype=np.float64)
    t, restart = np.asarray(t_s, dtype=np.float64), np.asarray(restart, dtype=bool)
    y = np.empty_like(d)
    y[0] = d[0]
    alpha = np.minimum(np.diff(t) / tau_s, 1.0)
    for k in range(1, d.shape[0]):
        a = alpha[k - 1]
        step = a * d[k] + (1.0 - a) * (y[k - 1] - (d[k] - d[k - 1]))
        y[k] = np.where(restart[k], d[k], step)
    return y


# --- all threats of a scenario -------------------------------------------------------------------


@dataclass(frozen=True)
class ThreatErrors:
    """The scenario's threats as errors at T epochs over N satellites and M receivers.

    ``pr_m (T, N)`` in each satellite's corrected pseudorange at the aircraft (ranging faults,
    ionospheric differential); ``rx_m (T, N, M)`` in each reference receiver's correction;
    per threat ``(n,)``: ``kind``, ``start_s``, ``end_s`` (inf: to the end), ``prn`` of the
    satellite it acts on or is aimed at.
    """

    pr_m: Array
    rx_m: Array
    kind: tuple[str, ...]
    start_s: Array
    end_s: Array
    prn: NDArray[np.int64]

    def active_at(self, t_s: ArrayLike) -> NDArray[np.bool_]:
        """``(T,)`` epochs at which at least one threat acts."""
        t = np.asarray(t_s, dtype=np.float64)[:, None]
        return np.any((t >= self.start_s) & (t < self.end_s), axis=-1)

    def corrected_pr_m(self) -> Array:
        """``(T, N)`` the total error in the corrected pseudoranges: ``pr_m + mean_j rx_m``
        (the broadcast correction is the mean of the M receivers' corrections)."""
        return self.pr_m + self.rx_m.mean(axis=-1)


def threat_errors(
    threats: Any,
    t_s: Array,
    prn: NDArray[np.int64],
    used: NDArray[np.bool_],
    air: Receiver,
    r_sat_e_m: Array,
    ref_lla: tuple[float, float, float],
    m_receivers: int,
    smoothing_tau_s: float,
    where_aircraft: Any,
) -> ThreatErrors:
    """Every threat of ``[[gbas.threats]]`` as pseudorange and correction errors.

    Parameters
    ----------
    threats : the scenario's threats.
    t_s : ``(T,)`` GBAS epochs, s.
    prn : ``(N,)`` PRNs; ``used (T, N)`` in the solution.
    air : lines of sight from the aircraft's GNSS antenna.
    r_sat_e_m : ``(T, N, 3)`` satellite ECEF positions (the ground station's lines of sight).
    ref_lla : the GBAS reference point ``(lat_rad, lon_rad, h_m)``, origin of the front's plane.
    m_receivers : M. ``smoothing_tau_s``: carrier smoothing τ, s.
    where_aircraft : :class:`cosim.approach.Deviations` at the epochs (``dist_to_ltp_m``,
        ``h_above_ltp_m``: starts by height or distance).
    """
    T, N = used.shape
    pr = np.zeros((T, N))
    rx = np.zeros((T, N, m_receivers))
    kinds, starts, ends, prns = [], [], [], []
    ground = None
    for i, th in enumerate(threats):
        where = f"gbas.threats[{i}]"
        t0, t1 = threat_window_s(
            th, where, t_s, where_aircraft.dist_to_ltp_m, where_aircraft.h_above_ltp_m
        )
        on = (t_s >= t0) & (t_s < t1)
        k0 = int(np.searchsorted(t_s, t0 - 1e-9))
        if k0 >= T:
            raise InputError(f"{where}: starts at {t0:g} s, after the last GBAS epoch")
        sat = select_satellite(th.satellite, where, prn, air.el_rad[k0], used[k0])
        age = np.where(on, t_s - t0, 0.0)
        if th.kind == "ranging":
            pr[:, sat] += np.where(on, th.step_m + th.ramp_mps * age, 0.0)
        elif th.kind == "reference-receiver":
            rx[:, sat, th.receiver - 1] += np.where(on, th.bias_m + th.ramp_mps * age, 0.0)
        else:
            if ground is None:
                lat, lon, h = (np.full(t_s.shape, x) for x in ref_lla)
                ground = Receiver(lat, lon, h, *elevation_azimuth(r_sat_e_m, lat, lon, h))
            delta = iono_front_differential_m(th, t_s, t0, k0, sat, air, ground, *ref_lla[:2])
            if th.smoothed:
                before = np.vstack([np.zeros((1, N), dtype=bool), used[:-1]])
                delta = smoothed_divergence_m(delta, t_s, smoothing_tau_s, used & ~before)
            pr += np.where(on[:, None] & used, delta, 0.0)
        kinds.append(th.kind)
        starts.append(t0)
        ends.append(t1)
        prns.append(int(prn[sat]))
    return ThreatErrors(
        pr,
        rx,
        tuple(kinds),
        np.asarray(starts, dtype=np.float64),
        np.asarray(ends, dtype=np.float64),
        np.asarray(prns, dtype=np.int64),
    )
