"""Scenario files: the TOML schema, its validation and its defaults — the ground floor.

A scenario is one TOML file under ``scenarios/``; every physical key carries its unit in its name
(``duration_s``, ``gm_sigma_mg``). The defaults *are* the default scenario (EDVE runway 26, three
aligned MEMS IMUs with the paper's Table I errors in corrected units, GBAS GAD B / AAD B with three
reference receivers), so a section or key left out takes the paper's or the standard's value.

Bad input raises :class:`cosim.errors.InputError` with one line naming the file, the field path,
the value and what is allowed (the command line exits with status 2). The sections' schemas are
``cosim.scenario_sections`` (importable from here), how its errors read
``cosim.scenario_errors``; this module assembles them, checks what
spans sections (the loop's clock, outages and threats against the duration) and reads and
writes scenario files.
"""

from __future__ import annotations

import hashlib
import importlib.resources
import json
import math
import tomllib
from datetime import UTC, datetime
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal

from pydantic import (
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from cosim.conventions import apply_paper_conventions
from cosim.errors import CosimError, InputError
from cosim.installation import (
    CO_LOCATED,
    INSTALLATION_FILE,
    Installation,
    imu_mounts,
    load_installation,
    looks_like_path,
    resolve_model_dir,
)
from cosim.scenario_errors import error_lines
from cosim.scenario_sections import AccelErrors as AccelErrors
from cosim.scenario_sections import ApproachConfig as ApproachConfig
from cosim.scenario_sections import CampaignConfig as CampaignConfig
from cosim.scenario_sections import CampaignConfiguration as CampaignConfiguration
from cosim.scenario_sections import EnvironmentConfig as EnvironmentConfig
from cosim.scenario_sections import FusionConfig as FusionConfig
from cosim.scenario_sections import GbasConfig as GbasConfig
from cosim.scenario_sections import GyroErrors as GyroErrors
from cosim.scenario_sections import ImuConfig as ImuConfig
from cosim.scenario_sections import ImuFault as ImuFault
from cosim.scenario_sections import IntegrityConfig as IntegrityConfig
from cosim.scenario_sections import NavigatorConfig as NavigatorConfig
from cosim.scenario_sections import Outage as Outage
from cosim.scenario_sections import TelemetryConfig as TelemetryConfig
from cosim.scenario_sections import _Section
from cosim.scenario_threats import check_threats_fit

DEFAULT_SCENARIO = "edve-rwy26"


class ScenarioMeta(_Section):
    """``[scenario]``: identity, clock and seed."""

    name: str = DEFAULT_SCENARIO
    description: str = "EDVE GLS RWY 26, 737 from 12 NM, three MEMS IMUs, one 10 s GPS outage"
    epoch_utc: datetime = datetime(2009, 11, 27, 10, 0, 0, tzinfo=UTC)  # the DLR flight trial day
    seed: int = Field(2010, ge=0)
    duration_s: float = Field(300.0, gt=0.0, le=7200.0)

    @field_validator("epoch_utc")
    @classmethod
    def _aware_utc(cls, v: datetime) -> datetime:
        if v.tzinfo is None:
            raise ValueError("must carry a timezone, e.g. 2009-11-27T10:00:00Z")
        return v.astimezone(UTC)


class AircraftConfig(_Section):
    """``[aircraft]``: the aircraft flown, where the approach starts and how it is guided.

    ``model`` is a shipped aircraft (``aircraft/<model>/``: 737, DHC6, c310) or the path of a
    directory holding an ``installation.toml`` (relative to the scenario file). What is the
    aircraft's — the JSBSim model, the approach configuration, where the IMUs and the GNSS antenna
    sit, the guidance gains — comes from that file (:mod:`cosim.installation`);
    ``[aircraft.installation]`` overrides any of its values (a partial ``installation.toml``),
    and :attr:`resolved` is the result. ``imu_set`` chooses where the IMUs sit: ``co-located``
    (every IMU at the CG: the paper) or a set of the installation.
    """

    model: str = "737"
    start_distance_m: float = Field(22000.0, gt=0.0, le=60000.0)
    start_height_offset_m: float = Field(0.0, ge=-300.0, le=300.0)
    guidance: Literal["truth", "navigator"] = "truth"
    # JSBSim integrates at this multiple of [imu] rate_hz (400 Hz at the default 100 Hz)
    jsbsim_steps_per_sample: int = Field(4, ge=1, le=20)
    guidance_rate_hz: float = Field(20.0, gt=0.0, le=100.0)  # GLS guidance (deviations) rate
    installation: dict[str, Any] = {}  # overrides of the aircraft's installation.toml
    imu_set: str = CO_LOCATED
    # the GNSS antenna at the CG instead of where the installation puts it (no lever arm: the
    # counterfactual no-lever-arm)
    antenna_at_cg: bool = False

    @field_validator("model")
    @classmethod
    def _aircraft(cls, v: str) -> str:
        try:
            d = resolve_model_dir(v)
        except InputError as exc:
            raise ValueError(str(exc).split(": ", 1)[1]) from None
        return str(d) if looks_like_path(v) else v

    @field_validator("installation")
    @classmethod
    def _installation(cls, v: dict[str, Any], info: ValidationInfo) -> dict[str, Any]:
        model = info.data.get("model")
        if model is not None:  # else the model's own error is reported
            try:
                resolved_installation(model, v)
            except InputError as exc:
                text = str(exc)
                if not text.startswith("scenario: "):
                    raise  # an error of the aircraft's own file: it names the file
                raise ValueError(text.removeprefix("scenario: aircraft.installation.")) from None
        return v

    @field_validator("imu_set")
    @classmethod
    def _imu_set(cls, v: str, info: ValidationInfo) -> str:
        model, over = info.data.get("model"), info.data.get("installation")
        if model is not None and over is not None:
            names = resolved_installation(model, over).set_names()
            if v not in names:
                raise ValueError(
                    f"not an IMU set of aircraft {model!r}; allowed: {', '.join(names)}"
                )
        return v

    @property
    def resolved(self) -> Installation:
        """The aircraft's installation with this scenario's overrides merged in."""
        return resolved_installation(self.model, self.installation)

    @property
    def directory(self) -> Path:
        """The aircraft's directory."""
        return resolve_model_dir(self.model)


def resolved_installation(model: str, overrides: dict[str, Any]) -> Installation:
    """The installation of aircraft ``model`` (name or directory) with ``overrides`` merged in."""
    key = json.dumps(overrides, sort_keys=True, default=str)
    return _resolved(str(resolve_model_dir(model)), key)


@lru_cache(maxsize=64)
def _resolved(directory: str, overrides_json: str) -> Installation:
    return load_installation(Path(directory), json.loads(overrides_json))


class Scenario(_Section):
    """A whole scenario; every section defaults to the default EDVE runway 26 scenario."""

    scenario: ScenarioMeta = ScenarioMeta()
    approach: ApproachConfig = ApproachConfig()
    aircraft: AircraftConfig = AircraftConfig()
    environment: EnvironmentConfig = EnvironmentConfig()
    imu: ImuConfig = ImuConfig()
    fusion: FusionConfig = FusionConfig()
    gbas: GbasConfig = GbasConfig()
    navigator: NavigatorConfig = NavigatorConfig()
    integrity: IntegrityConfig = IntegrityConfig()
    campaign: CampaignConfig = CampaignConfig()
    telemetry: TelemetryConfig = TelemetryConfig()

    @model_validator(mode="before")
    @classmethod
    def _paper_conventions(cls, data: Any) -> Any:
        integ = data.get("integrity") if isinstance(data, dict) else None
        if isinstance(integ, dict) and integ.get("paper_conventions") is True:
            return apply_paper_conventions(data)
        return data

    @model_validator(mode="after")
    def _heading_aid_rate(self) -> Scenario:
        rate, imu = self.navigator.heading_aid_rate_hz, self.imu.rate_hz
        if rate > 0.0 and abs(imu / rate - round(imu / rate)) > 1e-9:
            raise ValueError(
                f"navigator.heading_aid_rate_hz = {rate:g}: must divide imu.rate_hz = {imu:g} "
                f"(one aid measurement every whole number of IMU samples), or be 0 (off)"
            )
        return self

    @model_validator(mode="after")
    def _imus_fit_the_installation(self) -> Scenario:
        try:
            imu_mounts(self.aircraft.resolved, self.aircraft.imu_set, self.imu.count)
        except InputError as exc:
            raise ValueError(str(exc)) from None
        return self

    @model_validator(mode="after")
    def _outages_fit(self) -> Scenario:
        timed = sorted(
            (o.start_s, o.start_s + o.duration_s)
            for o in self.gbas.outages
            if o.start_s is not None
        )
        for start, end in timed:
            if end > self.scenario.duration_s:
                raise ValueError(
                    f"gbas.outages: outage {start:g}–{end:g} s ends after scenario.duration_s = "
                    f"{self.scenario.duration_s:g} s"
                )
        for (s0, e0), (s1, _) in zip(timed, timed[1:], strict=False):
            if s1 < e0:
                raise ValueError(f"gbas.outages: outages starting at {s0:g} s and {s1:g} s overlap")
        check_threats_fit(
            self.gbas.threats, self.scenario.duration_s, self.gbas.reference_receivers
        )
        for i, f in enumerate(self.imu.faults):
            if f.start_s >= self.scenario.duration_s:
                raise ValueError(
                    f"imu.faults[{i}].start_s = {f.start_s:g}: the flight ends first; allowed "
                    f"0 ≤ start_s < scenario.duration_s = {self.scenario.duration_s:g} s"
                )
        if self.telemetry.highres_imu_hz > self.imu.rate_hz:
            raise ValueError(
                f"telemetry.highres_imu_hz = {self.telemetry.highres_imu_hz:g}: above the IMU "
                f"rate; allowed 0 … imu.rate_hz = {self.imu.rate_hz:g} Hz"
            )
        window = self.integrity.ins_monitor_window_s * self.gbas.update_rate_hz
        if abs(window - round(window)) > 1e-6:
            raise ValueError(
                f"integrity.ins_monitor_window_s = {self.integrity.ins_monitor_window_s!r}: must "
                "be a whole multiple of the GBAS interval 1/gbas.update_rate_hz = "
                f"{1.0 / self.gbas.update_rate_hz:g} s"
            )
        self._check_clock()
        return self

    def _check_clock(self) -> None:
        """The loop's grid: IMU samples, output epochs and GBAS epochs nest, and the FDI test
        interval is whole IMU intervals."""
        rate, out_hz, gbas_hz = (
            self.imu.rate_hz,
            self.navigator.output_rate_hz,
            self.gbas.update_rate_hz,
        )
        for what, n in (
            (f"imu.rate_hz = {rate:g} / navigator.output_rate_hz = {out_hz:g}", rate / out_hz),
            (
                f"navigator.output_rate_hz = {out_hz:g} / gbas.update_rate_hz = {gbas_hz:g}",
                out_hz / gbas_hz,
            ),
            (
                f"fusion.fdi_test_interval_s = {self.fusion.fdi_test_interval_s!r} × imu.rate_hz",
                self.fusion.fdi_test_interval_s * rate,
            ),
        ):
            if abs(n - round(n)) > 1e-6 or round(n) < 1:
                raise ValueError(f"{what} = {n:g}: must be a whole number ≥ 1")

    def with_updates(self, updates: dict[str, Any]) -> Scenario:
        """A copy with ``{"section": {"key": value}}`` merged in (nested tables such as
        ``{"imu": {"accel": {...}}}`` merge key by key) and validated again."""
        return validate_scenario(
            _merged(self.model_dump(), updates), f"{self.scenario.name} (updated)"
        )


def _merged(data: dict[str, Any], updates: dict[str, Any]) -> dict[str, Any]:
    """``data`` with ``updates`` merged in: tables recursively, every other value replaced."""
    out = dict(data)
    for key, value in updates.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merged(out[key], value)
        else:
            out[key] = value
    return out


# --- loading ---------------------------------------------------------------


def validate_scenario(data: dict[str, Any], source: str = "<scenario>") -> Scenario:
    """Validate a parsed scenario; raise :class:`InputError` naming each bad field."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        errors: list[dict[str, Any]] = [dict(e) for e in exc.errors()]
        raise InputError("\n".join(error_lines(Scenario, source, errors))) from None


def scenario_dir() -> Path:
    """The shipped scenarios, inside the installed package (``cosim/scenarios``).

    In a checkout ``cosim/scenarios`` is a link to the top-level ``scenarios/`` that users
    browse; a wheel carries the files themselves. Either way they are read through
    :mod:`importlib.resources`, so an installed cosim runs the experiments it ships.

    Raises
    ------
    CosimError : the package has no scenarios (a broken installation; never a silent fallback).
    """
    root = importlib.resources.files("cosim") / "scenarios"
    if not isinstance(root, Path) or not (root / f"{DEFAULT_SCENARIO}.toml").is_file():
        raise CosimError(
            f"the installed cosim package has no shipped scenarios ({root}/{DEFAULT_SCENARIO}.toml "
            "is missing): reinstall cosim (pip install cosim, or pip install -e . in a checkout)"
        )
    return root


def load_scenario(path: str | Path) -> Scenario:
    """Load and validate a scenario file, or a shipped scenario by name (``edve-rwy26``)."""
    p = Path(path)
    if not p.exists() and not p.suffix and "/" not in str(path):
        shipped = scenario_dir() / f"{p}.toml"
        p = shipped if shipped.is_file() else p
    if not p.is_file():
        raise InputError(f"{path}: no such scenario file (shipped: {', '.join(shipped_names())})")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{p}: TOML syntax error: {exc}") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{p}: not a UTF-8 text file ({exc.reason})") from None
    telemetry = data.get("telemetry")
    if isinstance(telemetry, dict) and isinstance(telemetry.get("signing_key_file"), str):
        key = Path(telemetry["signing_key_file"]).expanduser()
        if not key.is_absolute():  # found next to the scenario file, as an aircraft directory
            data["telemetry"] = {**telemetry, "signing_key_file": str(p.resolve().parent / key)}
    aircraft = data.get("aircraft")
    if isinstance(aircraft, dict) and isinstance(aircraft.get("model"), str):
        model = aircraft["model"]
        if looks_like_path(model) and not Path(model).expanduser().is_absolute():
            # a user's aircraft directory is found next to the scenario file
            data["aircraft"] = {**aircraft, "model": str(p.resolve().parent / model)}
    return validate_scenario(data, str(p))


def default_scenario() -> Scenario:
    """The default EDVE runway 26 scenario, read from its shipped file (which equals the built-in
    defaults, :class:`Scenario` (); a test keeps them one)."""
    return load_scenario(scenario_dir() / f"{DEFAULT_SCENARIO}.toml")


def shipped_scenarios() -> list[Path]:
    """The shipped scenario files: the default first, then by name."""
    files = scenario_dir().glob("*.toml")
    return sorted(files, key=lambda p: (p.stem != DEFAULT_SCENARIO, p.stem))


def shipped_names() -> list[str]:
    """The names of the shipped scenarios (file stems)."""
    return [p.stem for p in shipped_scenarios()]


# --- writing the resolved scenario ---------------------------------------------------------------


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, datetime):
        return v.strftime("%Y-%m-%dT%H:%M:%SZ")
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _toml_table(prefix: str, table: dict[str, Any], out: list[str]) -> None:
    scalars = {k: v for k, v in table.items() if not isinstance(v, dict) and not _is_tables(v)}
    out.append(f"[{prefix}]")
    out.extend(f"{k} = {_toml_value(v)}" for k, v in scalars.items() if v is not None)
    out.append("")
    for k, v in table.items():
        if isinstance(v, dict):
            _toml_table(f"{prefix}.{k}", v, out)
        elif _is_tables(v):
            for item in v:
                out.append(f"[[{prefix}.{k}]]")
                out.extend(f"{ik} = {_toml_value(iv)}" for ik, iv in item.items() if iv is not None)
                out.append("")


def _is_tables(v: Any) -> bool:
    return isinstance(v, list) and len(v) > 0 and all(isinstance(x, dict) for x in v)


def scenario_to_toml(sc: Scenario) -> str:
    """The fully resolved scenario as TOML text (defaults filled in; loads back equal).

    A comment names the aircraft's installation file and the SHA-256 of the installation as
    resolved, so an edited aircraft file changes the text (and any hash of it).
    """
    resolved = json.dumps(sc.aircraft.resolved.model_dump(), sort_keys=True, default=str)
    digest = hashlib.sha256(resolved.encode("utf-8")).hexdigest()
    out = [
        "# cosim scenario, fully resolved (every default filled in)",
        f"# aircraft: {sc.aircraft.directory / INSTALLATION_FILE} (resolved sha256 {digest})",
        "",
    ]
    for section, table in sc.model_dump().items():
        _toml_table(section, table, out)
    return "\n".join(out)
