"""The JSBSim adapter: model loading, initial conditions, trim, environment and state reading.

This is the one place where JSBSim's imperial properties become SI (``cosim`` conventions).
What JSBSim gives and what cosim takes from it (docs/truth.md, checked on the 1.3.3 wheel):

- specific force at the CG: ``forces/fb{x,y,z}-total-lbs / inertia/mass-slugs`` (ft/s², body
  axes; aerodynamic + propulsive + gear forces, no gravity). ``accelerations/a-pilot-*`` is at the
  pilot's eye point, not the CG, and is not used;
- inertial body rate ω_ib^b: ``velocities/{p,q,r}i-rad_sec`` (``{p,q,r}-rad_sec`` are relative to
  the earth), and its derivative ``accelerations/{p,q,r}idot-rad_sec2``, from which JSBSim's
  rectangular (Euler) rate step ``ω(t + δt) = ω(t) + ω̇(t) δt`` moves the rate
  (``simulation/integrator/rate/rotational`` = 1);
- the CG in the structural frame (x aft, y right, z up): ``inertia/cg-{x,y,z}-in``; it moves as
  the fuel burns;
- position ``position/lat-geod-rad``, ``position/long-gc-rad``, ``position/geod-alt-ft``
  (above the WGS-84 ellipsoid), NED velocity ``velocities/v-{north,east,down}-fps``, attitude
  ``attitude/{phi,theta,psi}-rad`` (psi: true heading).

JSBSim's propagation runs first in each frame, then the forces are computed at the new state, so
the forces read after ``run()`` belong to the state read with them and drive the next step.

Gravity: JSBSim moves the aircraft in a J2 gravity field, cosim's navigation equation (eq. 3)
uses WGS-84 normal gravity (``cosim.geo.gravity_n``); near EDVE they differ by ≈ 5e-5 m/s²
(mostly north), enough to drift a strapdown by metres in 300 s. cosim's world has normal
gravity: the recorded specific force is JSBSim's kinematic acceleration minus normal gravity,
``f^b = F^b/m + C_bn (g_J2^n − γ^n)`` (eq. T3, :func:`gravity_difference_n`), so that the
navigation equation holds exactly along JSBSim's trajectory. The dynamics JSBSim computed are
unaffected (the difference is 5e-6 g).
"""

from __future__ import annotations

import contextlib
import ctypes
import io
import math
import operator
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import jsbsim
import numpy as np
from numpy.typing import NDArray

from cosim import geo
from cosim.errors import InputError
from cosim.installation import Installation

FT_M = 0.3048
KT_MPS = 1852.0 / 3600.0

# JSBSim's gravity (FGInertial, WGS-84 + J2; imperial in its source, SI here)
JSBSIM_GM_M3PS2 = 14.0764417572e15 * FT_M**3
JSBSIM_J2 = 1.08262982e-3
JSBSIM_A_M = 20925646.32546 * FT_M

# MIL-F-8785C turbulence (JSBSim "milspec"/"tustin"): wind at 20 ft [kt] and the probability-of-
# exceedance index of JSBSim's table (3: 1e-2 light, 4: 1e-3 moderate, 6: 1e-5 severe).
TURBULENCE_LEVELS = {"light": (15.0, 3), "moderate": (30.0, 4), "severe": (45.0, 6)}
TURBULENCE_TYPES = {"milspec": 3, "tustin": 4}  # atmosphere/turb-type

STATE_PROPERTIES = (
    "position/lat-geod-rad",
    "position/long-gc-rad",
    "position/geod-alt-ft",
    "velocities/v-north-fps",
    "velocities/v-east-fps",
    "velocities/v-down-fps",
    "attitude/phi-rad",
    "attitude/theta-rad",
    "attitude/psi-rad",
    "velocities/vc-kts",
    "aero/alpha-rad",
    "fcs/throttle-cmd-norm[0]",
    "gear/wow",
)
_IMU_PROPERTIES = (
    "forces/fbx-total-lbs",
    "forces/fby-total-lbs",
    "forces/fbz-total-lbs",
    "inertia/mass-slugs",
    "velocities/pi-rad_sec",
    "velocities/qi-rad_sec",
    "velocities/ri-rad_sec",
    "accelerations/pidot-rad_sec2",
    "accelerations/qidot-rad_sec2",
    "accelerations/ridot-rad_sec2",
)
_CG_PROPERTIES = ("inertia/cg-x-in", "inertia/cg-y-in", "inertia/cg-z-in")
IN_M = 0.0254


def jsbsim_root() -> Path:
    """The data directory of the installed jsbsim wheel (aircraft, engines, systems)."""
    return Path(jsbsim.get_default_root_dir())


def _libc_flush() -> None:
    """Flush C stdio before fd 1 moves back (for output that bypasses the binding)."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).fflush(None)


class _Discard(io.TextIOBase):
    """A text stream that drops what it is given."""

    def write(self, s: str) -> int:
        return len(s)


@contextlib.contextmanager
def jsbsim_output(capture: bool = False) -> Iterator[list[str]]:
    """JSBSim's own output kept off stdout for the duration (``--json`` owns stdout).

    The jsbsim binding writes JSBSim's ``std::cout`` to Python's ``sys.stdout``; that is
    swapped for a sink (and file descriptor 1 for /dev/null, for anything written on C stdout
    directly). With ``capture`` the text is appended to the yielded list on exit (for error
    messages), else dropped.
    """
    sys.stdout.flush()
    saved = os.dup(1)
    lines: list[str] = []
    sink: io.TextIOBase = io.StringIO() if capture else _Discard()
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
        with contextlib.redirect_stdout(sink):
            yield lines
    finally:
        _libc_flush()
        os.dup2(saved, 1)
        os.close(saved)
        if isinstance(sink, io.StringIO):
            lines.extend(sink.getvalue().splitlines())


_COMPLAINTS = ("could not", "cannot", "failed", "error", "not found", "unknown", "problem")


def _complaint(lines: list[str]) -> str:
    """JSBSim's first line saying what went wrong (else its first line); words inside paths
    do not count."""
    said = [ln.strip() for ln in lines if ln.strip()]

    def complains(line: str) -> bool:
        words = " ".join(w for w in line.lower().split() if "/" not in w)
        return any(c in words for c in _COMPLAINTS)

    return next((ln for ln in said if complains(ln)), said[0] if said else "no message")


def open_fdm(installation: Installation, directory: Path, dt_s: float) -> Any:
    """A quiet JSBSim instance with the aircraft's model loaded, integrating at ``dt_s`` [s].

    The model is the jsbsim wheel's ``aircraft/<model>/<model>.xml`` (``[jsbsim] source =
    "wheel"``) or the aircraft directory's own ``<model>.xml`` (``"directory"``: engines and
    systems are looked for in its ``Engines/`` and ``Systems/`` first, then in the wheel's).

    Raises
    ------
    InputError
        JSBSim could not load the model (the message gives JSBSim's first complaint).
    """
    model, source = installation.jsbsim.model, installation.jsbsim.source
    root = jsbsim_root()
    where = root / "aircraft" / model if source == "wheel" else Path(directory)
    xml = where / f"{model}.xml"
    if not xml.is_file():
        raise InputError(
            f"{Path(directory) / 'installation.toml'}: jsbsim.model = {model!r} "
            f"(source = {source!r}): {xml} does not exist"
        )
    jsbsim.FGJSBBase().debug_lvl = 0  # no start-up banner
    with jsbsim_output(capture=True) as said:  # at JSBSim's debug level 1 it says what fails
        fdm = jsbsim.FGFDMExec(str(root), None)
        if source == "wheel":
            ok = fdm.load_model(model)
        else:
            ok = fdm.load_model_with_paths(
                model, str(where), str(root / "engine"), str(root / "systems"), False
            )
        fdm.set_debug_level(0)
    if not ok:
        raise InputError(
            f"jsbsim.model = {model!r}: JSBSim could not load {xml}: {_complaint(said)}"
        )
    fdm.disable_input()  # the 737 (and others) would listen on TCP/UDP sockets ...
    fdm.disable_output()  # ... or write output files of their own
    fdm.set_dt(dt_s)
    return fdm


def set_initial_conditions(
    fdm: Any,
    lat_rad: float,
    lon_rad: float,
    h_m: float,
    course_rad: float,
    kcas: float,
    gamma_rad: float,
    terrain_h_m: float,
    alpha_rad: float | None = None,
) -> None:
    """Set JSBSim's ``ic/`` properties (heights ellipsoidal [m], speed CAS [kt]).

    Position first: JSBSim keeps the true airspeed, so a later height change would move the CAS.
    """
    fdm["ic/lat-geod-rad"] = lat_rad
    fdm["ic/long-gc-rad"] = lon_rad
    fdm["ic/terrain-elevation-ft"] = terrain_h_m / FT_M
    fdm["ic/h-sl-ft"] = h_m / FT_M  # JSBSim's sea level is the WGS-84 ellipsoid here
    fdm["ic/psi-true-rad"] = course_rad
    fdm["ic/phi-rad"] = 0.0
    fdm["ic/vc-kts"] = kcas
    fdm["ic/gamma-rad"] = gamma_rad
    if alpha_rad is not None:
        fdm["ic/alpha-rad"] = alpha_rad


def configure(fdm: Any, flaps_norm: float, gear_down: bool) -> None:
    """Engines running, flaps and gear commanded (before ``run_ic``, docs/truth.md).

    Piston engines also get mixture rich, both magnetos, the starter and propellers at full
    RPM (harmless properties for a jet); :func:`start_engines` after ``run_ic`` runs them.
    """
    fdm["propulsion/magneto_cmd"] = 3
    fdm["propulsion/starter_cmd"] = 1
    for i in range(fdm.get_propulsion().get_num_engines()):
        fdm[f"fcs/mixture-cmd-norm[{i}]"] = 1.0
        fdm[f"fcs/advance-cmd-norm[{i}]"] = 1.0
        fdm[f"propulsion/engine[{i}]/set-running"] = 1
    fdm["fcs/flap-cmd-norm"] = flaps_norm
    fdm["gear/gear-cmd-norm"] = 1.0 if gear_down else 0.0


def start_engines(fdm: Any) -> None:
    """All engines running (after the first ``run_ic``; piston engines need it then)."""
    fdm["propulsion/set-running"] = -1


def set_environment(fdm: Any, env: Any, seed: int) -> None:
    """Steady wind, turbulence (MIL-F-8785C Dryden "milspec" or "tustin") and its seed."""
    speed_fps = env.wind_speed_kt * KT_MPS / FT_M
    frm = math.radians(env.wind_from_deg)
    fdm["atmosphere/wind-north-fps"] = -speed_fps * math.cos(frm)  # blows *from* wind_from_deg
    fdm["atmosphere/wind-east-fps"] = -speed_fps * math.sin(frm)
    fdm["atmosphere/randomseed"] = seed + 1  # JSBSim treats seeds 0 and 1 alike
    if env.turbulence == "none":
        fdm["atmosphere/turb-type"] = 0
        return
    w20_kt, severity = TURBULENCE_LEVELS[env.turbulence]
    fdm["atmosphere/turb-type"] = TURBULENCE_TYPES[env.turbulence_model]
    fdm["atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"] = w20_kt * KT_MPS / FT_M
    fdm["atmosphere/turbulence/milspec/severity"] = severity


def start_gust(fdm: Any, env: Any) -> None:
    """A 1−cos gust from ``wind_from_deg`` (JSBSim cosine gust in the local NED frame)."""
    half = env.gust_duration_s / 2.0
    frm = math.radians(env.wind_from_deg)
    fdm["atmosphere/cosine-gust/startup-duration-sec"] = half
    fdm["atmosphere/cosine-gust/steady-duration-sec"] = 0.0
    fdm["atmosphere/cosine-gust/end-duration-sec"] = half
    fdm["atmosphere/cosine-gust/magnitude-ft_sec"] = env.gust_speed_kt * KT_MPS / FT_M
    fdm["atmosphere/cosine-gust/frame"] = 3  # local NED
    fdm["atmosphere/cosine-gust/X-velocity-ft_sec"] = -math.cos(frm)
    fdm["atmosphere/cosine-gust/Y-velocity-ft_sec"] = -math.sin(frm)
    fdm["atmosphere/cosine-gust/Z-velocity-ft_sec"] = 0.0
    fdm["atmosphere/cosine-gust/start"] = 1


class Probe:
    """Fast readers of JSBSim properties (property nodes), converted to SI."""

    def __init__(self, fdm: Any) -> None:
        pm = fdm.get_property_manager()
        self._imu = [pm.get_node(p).get_double_value for p in _IMU_PROPERTIES]
        self._state = [pm.get_node(p).get_double_value for p in STATE_PROPERTIES]
        self._cg = [pm.get_node(p).get_double_value for p in _CG_PROPERTIES]

    def imu(self) -> tuple[float, ...]:
        """``(fx, fy, fz, p, q, r, ṗ, q̇, ṙ)``: specific force at the CG [m/s²], ω_ib^b [rad/s]
        and ω̇_ib^b [rad/s²], body axes."""
        fx, fy, fz, m, p, q, r, pd, qd, rd = map(operator.call, self._imu)
        k = FT_M / m  # lbf / slug = ft/s²
        return fx * k, fy * k, fz * k, p, q, r, pd, qd, rd

    def cg_m(self) -> tuple[float, float, float]:
        """The CG in the structural frame (x aft, y right, z up) [m]."""
        x, y, z = map(operator.call, self._cg)
        return x * IN_M, y * IN_M, z * IN_M

    def state(self) -> tuple[float, ...]:
        """``(lat, lon, h, vn, ve, vd, roll, pitch, yaw, kcas, alpha, throttle, wow)`` in SI
        (radians, metres, m/s; CAS in kt; wow 0/1)."""
        lat, lon, h, vn, ve, vd, phi, th, psi, kcas, alpha, thr, wow = map(
            operator.call, self._state
        )
        return (
            lat,
            lon,
            h * FT_M,
            vn * FT_M,
            ve * FT_M,
            vd * FT_M,
            phi,
            th,
            psi,
            kcas,
            alpha,
            thr,
            wow,
        )


class Controls:
    """Fast writers of the autopilot's JSBSim commands (property nodes): what
    ``fdm[name] = value`` sets, without looking the name up at every step."""

    def __init__(self, fdm: Any) -> None:
        pm = fdm.get_property_manager()
        self._elevator = pm.get_node("fcs/elevator-cmd-norm").set_double_value
        self._aileron = pm.get_node("fcs/aileron-cmd-norm").set_double_value
        n = fdm.get_propulsion().get_num_engines()
        self._throttles = [
            pm.get_node(f"fcs/throttle-cmd-norm[{i}]").set_double_value for i in range(n)
        ]

    def command(self, elevator: float, aileron: float, throttle: float) -> None:
        """Elevator and aileron commands and every engine's throttle (normalised)."""
        self._elevator(elevator)
        self._aileron(aileron)
        for set_throttle in self._throttles:
            set_throttle(throttle)


def gravity_difference_n(lat_rad: NDArray, lon_rad: NDArray, h_m: NDArray) -> NDArray:
    """``g_J2^n − γ^n (..., 3)`` [m/s²]: JSBSim's gravity minus WGS-84 normal gravity, NED.

    JSBSim's gravity is the J2 gravitation (``FGInertial::GetGravityJ2``, Stevens & Lewis
    eq. 1.4-16) minus the centrifugal acceleration ``ω_ie × (ω_ie × r)`` at the position.
    """
    r = geo.lla_to_ecef(lat_rad, lon_rad, h_m)
    rr = np.linalg.norm(r, axis=-1)
    s2 = (r[..., 2] / rr) ** 2  # sin² of the geocentric latitude
    pre = 1.5 * JSBSIM_J2 * (JSBSIM_A_M / rr) ** 2
    gm = JSBSIM_GM_M3PS2 / rr**3
    g_e = (
        -gm[..., None]
        * r
        * np.stack(
            [
                1.0 + pre * (1.0 - 5.0 * s2),
                1.0 + pre * (1.0 - 5.0 * s2),
                1.0 + pre * (3.0 - 5.0 * s2),
            ],
            axis=-1,
        )
    )
    w2 = geo.OMEGA_IE_RADPS**2
    g_e[..., 0] += w2 * r[..., 0]  # − ω × (ω × r) for ω along z
    g_e[..., 1] += w2 * r[..., 1]
    g_n = np.einsum("...ij,...j->...i", geo.ecef_to_ned_matrix(lat_rad, lon_rad), g_e)
    return g_n - geo.gravity_n(lat_rad, h_m)
