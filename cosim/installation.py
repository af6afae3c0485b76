"""Aircraft as data: ``aircraft/<name>/installation.toml``, its schema, and where IMUs and antenna sit.

Every aircraft cosim flies is a directory — ``aircraft/<name>/`` in the repository (the package
reaches it as ``cosim/aircraft``, read through :func:`aircraft_dir` only), or any directory of a
user's — holding one ``installation.toml``: what is the aircraft's and not the scenario's.

- ``[jsbsim]`` the JSBSim model flown: a model shipped in the jsbsim wheel, by name
  (``source = "wheel"``), or the directory's own ``<model>.xml`` in JSBSim's layout, with its
  ``Engines/`` and ``Systems/`` beside it (``source = "directory"``);
- ``[approach]`` the approach configuration: speed [KCAS], flaps, gear, flare height, the angle
  of attack taken as the stall;
- ``[gnss_antenna]`` and ``[imu_sets.<set>]`` where the GNSS antenna and the IMUs sit, in
  JSBSim's structural frame (x aft, y right, z up, the frame of the model's ``<location>``
  elements; ``location_in`` or ``location_m``) and, for an IMU, how its axes are turned from the
  body axes (``orientation_deg`` = roll, pitch, yaw, as JSBSim's ``<orientation>`` of a sensor);
- ``[guidance]`` the autopilot's gains and limits (``cosim.flight.autopilot``), tuned per aircraft.

A scenario names the aircraft (``[aircraft] model = "737"`` or a path) and may override any value
in ``[aircraft.installation]`` (a partial ``installation.toml``). Besides the sets of the file,
every aircraft has the set ``co-located``: every IMU at the CG, the paper's installation.

A point p of the structural frame [m] lies at ``r_b = C_bs (p − p_cg)`` from the CG in body axes
(x forward, y right, z down), ``C_bs = diag(−1, 1, −1)`` (:func:`structural_to_body_m`); the CG
moves as fuel burns (JSBSim's ``inertia/cg-{x,y,z}-in``), so r_b follows it.

Bad values raise :class:`cosim.errors.InputError` naming the file, the field, the value and what is
allowed (exit status 2).
"""

from __future__ import annotations

import math
import os
import tomllib
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from cosim.errors import InputError

IN_M = 0.0254
INSTALLATION_FILE = "installation.toml"
CO_LOCATED = "co-located"  # the built-in set: every IMU at the CG (the paper)
C_BODY_STRUCTURAL = np.diag([-1.0, 1.0, -1.0])  # structural (x aft, y right, z up) -> body FRD

Vector = tuple[float, float, float]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class JsbsimModel(_Section):
    """``[jsbsim]``: the JSBSim model flown."""

    model: str = Field(min_length=1)
    # "wheel": aircraft/<model>/<model>.xml of the installed jsbsim package; "directory": this
    # directory's own <model>.xml, with Engines/ and Systems/ beside it (JSBSim's layout)
    source: Literal["wheel", "directory"] = "wheel"


class ApproachSetup(_Section):
    """``[approach]``: how the aircraft flies the final approach."""

    speed_kcas: float = Field(gt=40.0, le=250.0)
    flaps_norm: float = Field(ge=0.0, le=1.0)  # fcs/flap-cmd-norm
    gear_down: bool = True
    flare_height_m: float = Field(
        ge=0.0, le=30.0
    )  # CG height above touchdown where the flare starts
    stall_alpha_deg: float = Field(gt=5.0, le=30.0)  # flight envelope: above it a stall


class Location(_Section):
    """A point in JSBSim's structural frame (x aft, y right, z up): ``location_in`` or ``location_m``."""

    location_in: Vector | None = None
    location_m: Vector | None = None

    @model_validator(mode="after")
    def _one_location(self) -> Location:
        given = [v for v in (self.location_in, self.location_m) if v is not None]
        if len(given) != 1:
            raise ValueError("give exactly one of location_in, location_m (structural frame)")
        if not all(math.isfinite(x) and abs(x) < 1e5 for x in given[0]):
            raise ValueError(f"location {list(given[0])} must be finite (and inside 1e5 units)")
        return self

    @property
    def structural_m(self) -> NDArray[np.float64]:
        """(3,) the point in the structural frame [m]."""
        if self.location_m is not None:
            return np.array(self.location_m, dtype=np.float64)
        return np.array(self.location_in, dtype=np.float64) * IN_M


class ImuMount(Location):
    """One IMU of a set: where it sits and how its axes are turned from the body axes."""

    orientation_deg: Vector = (0.0, 0.0, 0.0)  # roll, pitch, yaw of the IMU axes from the body's

    @field_validator("orientation_deg")
    @classmethod
    def _angles(cls, v: Vector) -> Vector:
        if not all(math.isfinite(a) and -360.0 <= a <= 360.0 for a in v):
            raise ValueError("must be three finite angles in [-360, 360] deg (roll, pitch, yaw)")
        return v


class ImuSet(_Section):
    """``[imu_sets.<name>]``: IMU positions of one installation choice (scenarios use the first K)."""

    description: str = ""
    imus: list[ImuMount] = Field(min_length=1, max_length=12)


class GuidanceGains(_Section):
    """``[guidance]``: the autopilot's gains and limits (``cosim.flight.autopilot`` eq. F1–F6).

    Defaults: the 737's tuning (flaps full, 3° path); an aircraft's file states its own.
    """

    k_h_ps: float = Field(0.15, gt=0.0, le=5.0)  # F1: vertical deviation -> flight path [1/s]
    k_h_near_m: float = Field(3000.0, ge=0.0)  # ... scaled by near / distance inside this [m]
    k_h_scale_max: float = Field(3.0, ge=1.0, le=20.0)  # ... up to this factor
    gamma_corr_max_rad: float = Field(0.05, gt=0.0, le=0.2)  # flight path about the path
    k_gamma: float = Field(2.0, gt=0.0, le=20.0)  # F2 [rad pitch / rad flight path]
    k_gamma_i_ps: float = Field(0.5, ge=0.0, le=10.0)
    pitch_corr_max_deg: float = Field(6.0, gt=0.0, le=20.0)  # pitch command about the trim
    k_y_ps: float = Field(0.15, gt=0.0, le=5.0)  # F3: lateral deviation -> track [1/s]
    track_corr_max_rad: float = Field(0.5, gt=0.0, le=1.5)  # track about the course
    k_track: float = Field(2.5, gt=0.0, le=20.0)  # F4 [rad bank / rad track]
    bank_max_deg: float = Field(10.0, gt=0.0, le=45.0)
    k_theta: float = Field(8.0, gt=0.0, le=100.0)  # pitch attitude -> elevator [1/rad]
    k_theta_i_ps: float = Field(2.0, ge=0.0, le=100.0)
    k_q_s: float = Field(2.5, ge=0.0, le=100.0)  # pitch-rate damping [s]
    k_phi: float = Field(2.0, gt=0.0, le=100.0)  # roll attitude -> aileron [1/rad]
    k_phi_i_ps: float = Field(0.5, ge=0.0, le=100.0)
    k_p_s: float = Field(0.5, ge=0.0, le=100.0)  # roll-rate damping [s]
    k_v_pkt: float = Field(0.05, gt=0.0, le=1.0)  # F6: airspeed -> throttle [1/kt]
    k_v_i_pkts: float = Field(0.01, ge=0.0, le=1.0)
    k_thr_gamma: float = Field(3.0, ge=0.0, le=50.0)  # F6: flight-path error -> throttle [1/rad]
    flare_tau_s: float = Field(2.5, gt=0.0, le=20.0)  # F5


class Installation(_Section):
    """A whole ``installation.toml`` (see the module docstring)."""

    description: str = ""
    jsbsim: JsbsimModel
    approach: ApproachSetup
    gnss_antenna: Location
    imu_sets: dict[str, ImuSet] = {}
    guidance: GuidanceGains = GuidanceGains()

    @field_validator("imu_sets")
    @classmethod
    def _set_names(cls, v: dict[str, ImuSet]) -> dict[str, ImuSet]:
        for name in v:
            if name == CO_LOCATED:
                raise ValueError(f"'{CO_LOCATED}' is built in (every IMU at the CG); name it else")
            if not name or not all(c.isalnum() or c in "-_" for c in name):
                raise ValueError(f"set name {name!r}: letters, digits, '-' or '_' only")
        return v

    def set_names(self) -> list[str]:
        """The IMU sets a scenario may choose: ``co-located`` and the file's."""
        return [CO_LOCATED, *self.imu_sets]


# --- where the aircraft are ---------------------------------------------------------------------


def aircraft_root() -> Path:
    """The directory of the shipped aircraft (``aircraft/`` of the repository, ``cosim/aircraft``
    of the installed package)."""
    return Path(str(resources.files("cosim") / "aircraft"))


def aircraft_dir(name: str) -> Path:
    """The directory of the shipped aircraft ``name`` (``aircraft/<name>/``)."""
    return aircraft_root() / name


def shipped_aircraft() -> list[str]:
    """Names of the shipped aircraft: the directories of :func:`aircraft_root` with an
    ``installation.toml``, the default (737) first."""
    root = aircraft_root()
    if not root.is_dir():
        return []
    names = sorted(d.name for d in root.iterdir() if (d / INSTALLATION_FILE).is_file())
    return sorted(names, key=lambda n: n != "737")


def looks_like_path(model: str) -> bool:
    """A scenario's ``aircraft.model`` names a directory (not a shipped aircraft) when it holds a
    path separator or starts with ``.`` or ``~``."""
    return "/" in model or os.sep in model or model.startswith((".", "~"))


def resolve_model_dir(model: str, base_dir: Path | None = None) -> Path:
    """The aircraft directory of a scenario's ``aircraft.model``.

    A shipped aircraft by name, or a directory holding ``installation.toml`` (relative paths
    against ``base_dir``, the scenario file's directory, else the working directory).

    Raises
    ------
    InputError
        Neither (the message lists the shipped aircraft).
    """
    if not looks_like_path(model):
        if model in shipped_aircraft():
            return aircraft_dir(model)
        raise InputError(
            f"aircraft.model = {model!r}: not an aircraft of cosim; shipped: "
            f"{', '.join(shipped_aircraft())} (or give the path of a directory holding "
            f"{INSTALLATION_FILE})"
        )
    p = Path(model).expanduser()
    if not p.is_absolute() and base_dir is not None:
        p = base_dir / p
    if not (p / INSTALLATION_FILE).is_file():
        what = (
            "no such directory" if not p.is_dir() else f"the directory has no {INSTALLATION_FILE}"
        )
        raise InputError(f"aircraft.model = {model!r}: {what} ({p})")
    return p.resolve()


# --- reading and merging ---------------------------------------------------------------------------


def _format(source: str, prefix: str, err: dict[str, Any]) -> str:
    path = ".".join(f"[{p}]" if isinstance(p, int) else str(p) for p in err["loc"])
    path = (prefix + path).replace(".[", "[")
    msg = err["msg"].removeprefix("Value error, ")
    if err["type"] == "extra_forbidden":
        return f"{source}: unknown key '{path}'"
    value = err.get("input")
    shown = "" if isinstance(value, dict) else f" = {value!r}"
    return f"{source}: {path}{shown}: {msg}" if path else f"{source}: {msg}"


def validate_installation(data: dict[str, Any], source: str, prefix: str = "") -> Installation:
    """Validate a parsed installation; :class:`InputError` naming ``source`` and the field."""
    try:
        return Installation.model_validate(data)
    except ValidationError as exc:
        raise InputError(
            "\n".join(_format(source, prefix, dict(e)) for e in exc.errors())
        ) from None


@lru_cache(maxsize=64)
def _read(path: Path, mtime_ns: int, size: int) -> dict[str, Any]:
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: TOML syntax error: {exc}") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not a UTF-8 text file ({exc.reason})") from None


def read_installation_data(directory: Path) -> dict[str, Any]:
    """The parsed ``installation.toml`` of an aircraft directory (cached while unchanged)."""
    path = Path(directory) / INSTALLATION_FILE
    try:
        st = path.stat()
    except OSError as exc:
        raise InputError(f"{path}: cannot read the installation ({exc.strerror})") from None
    return _read(path, st.st_mtime_ns, st.st_size)


def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` merged into ``base`` table by table (a value of ``over`` replaces the base's; a
    table giving a location, ``location_in`` or ``location_m``, replaces the base's table whole,
    so that a point can be given in the other unit)."""
    out = dict(base)
    for k, v in over.items():
        merge = isinstance(v, dict) and isinstance(out.get(k), dict)
        if merge and not ({"location_in", "location_m"} & set(v)):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def load_installation(directory: Path, overrides: dict[str, Any] | None = None) -> Installation:
    """The installation of an aircraft directory with a scenario's overrides merged in.

    The file is validated on its own first (errors name the file), then with the overrides
    (errors name ``aircraft.installation.<field>`` of the scenario).
    """
    data = read_installation_data(directory)
    inst = validate_installation(data, str(Path(directory) / INSTALLATION_FILE))
    if inst.jsbsim.source == "directory":
        xml = Path(directory) / f"{inst.jsbsim.model}.xml"
        if not xml.is_file():
            raise InputError(
                f"{Path(directory) / INSTALLATION_FILE}: jsbsim.model = {inst.jsbsim.model!r} "
                f"with source = 'directory': {xml} does not exist"
            )
    if not overrides:
        return inst
    return validate_installation(
        deep_merge(data, overrides), "scenario", prefix="aircraft.installation."
    )


# --- geometry ----------------------------------------------------------------------------------------


def structural_to_body_m(p_structural_m: ArrayLike, cg_structural_m: ArrayLike) -> NDArray:
    """``r_b = C_bs (p − p_cg)``: structural points ``(..., 3)`` [m] from the CG ``(..., 3)`` [m]
    (broadcast), in body axes (x forward, y right, z down) [m]."""
    d = np.asarray(p_structural_m, dtype=np.float64) - np.asarray(cg_structural_m, np.float64)
    return d * np.diag(C_BODY_STRUCTURAL)


def imu_mounts(inst: Installation, imu_set: str, count: int) -> list[ImuMount] | None:
    """The first ``count`` IMUs of a set (None for ``co-located``: every IMU at the CG).

    Raises
    ------
    InputError
        An unknown set, or one with fewer than ``count`` IMUs.
    """
    if imu_set == CO_LOCATED:
        return None
    if imu_set not in inst.imu_sets:
        raise InputError(
            f"aircraft.imu_set = {imu_set!r}: not a set of this aircraft; allowed: "
            f"{', '.join(inst.set_names())}"
        )
    imus = inst.imu_sets[imu_set].imus
    if count > len(imus):
        raise InputError(
            f"aircraft.imu_set = {imu_set!r} holds {len(imus)} IMU(s); imu.count = {count} needs "
            f"as many (or choose '{CO_LOCATED}')"
        )
    return list(imus[:count])
