"""Scenario files: the TOML schema, its validation and its defaults — the ground floor.

A scenario is one TOML file under ``scenarios/``; every physical key carries its unit in its name
(``duration_s``, ``gm_sigma_mg``). The defaults *are* the default scenario (EDVE runway 26, three
aligned MEMS IMUs with the paper's Table I errors in corrected units, GBAS GAD B / AAD B with three
reference receivers), so a section or key left out takes the paper's or the standard's value.

Bad input raises :class:`cosim.errors.InputError` with one line naming the file, the field path,
the value and what is allowed (the command line exits with status 2).
"""

from __future__ import annotations

import difflib
import hashlib
import importlib.resources
import json
import math
import tomllib
from datetime import UTC, datetime
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal, get_args

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from cosim.authorities import (
    PAPER_TABLE_I,
    PAPER_TEXT_ACCEL_GM_SIGMA_MG,
)
from cosim.conventions import COUNTERFACTUAL_NAMES, apply_paper_conventions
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
from cosim.scenario_threats import THREAT_KINDS, Threat, check_threats_fit

DEFAULT_SCENARIO = "edve-rwy26"


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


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


class ApproachConfig(_Section):
    """``[approach]``: the FAS data block (Annex 10 Att. D Table D-1) of the approach flown.

    Defaults: EDVE runway 26 threshold (OurAirports, DOMAIN.md 3) as LTP, the runway 08 end as FPAP;
    heights ellipsoidal = MSL elevation 87.8 m + geoid undulation ≈ 40 m (EGM96, approximate [U]).
    """

    airport: str = "EDVE"
    runway: str = "26"
    ltp_lat_deg: float = Field(52.320297, ge=-90.0, le=90.0)
    ltp_lon_deg: float = Field(10.575681, ge=-180.0, le=180.0)
    ltp_h_m: float = Field(127.8, ge=-512.0, le=6041.5)
    fpap_lat_deg: float = Field(52.318401, ge=-90.0, le=90.0)
    fpap_lon_deg: float = Field(10.542100, ge=-180.0, le=180.0)
    glide_path_angle_deg: float = Field(3.0, gt=0.0, le=7.0)
    tch_m: float = Field(15.0, ge=0.0, le=1638.35)
    course_width_m: float = Field(105.0, ge=80.0, le=143.75)
    fasval_m: float = Field(10.0, gt=0.0, le=25.4)
    faslal_m: float = Field(40.0, gt=0.0, le=50.8)
    geoid_undulation_m: float = Field(40.0, ge=-120.0, le=120.0)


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


class EnvironmentConfig(_Section):
    """``[environment]``: steady wind, turbulence and a discrete gust."""

    wind_from_deg: float = Field(0.0, ge=0.0, lt=360.0)
    wind_speed_kt: float = Field(0.0, ge=0.0, le=60.0)
    turbulence: Literal["none", "light", "moderate", "severe"] = "none"
    turbulence_model: Literal["milspec", "tustin"] = "milspec"
    gust_speed_kt: float = Field(0.0, ge=0.0, le=40.0)
    gust_start_s: float = Field(0.0, ge=0.0)
    gust_duration_s: float = Field(0.0, ge=0.0)
    turbulence_seed: int = Field(0, ge=0, le=2**31 - 1)  # JSBSim's turbulence random stream

    @model_validator(mode="after")
    def _gust_has_a_duration(self) -> EnvironmentConfig:
        if self.gust_speed_kt > 0.0 and self.gust_duration_s <= 0.0:
            raise ValueError("a gust (gust_speed_kt > 0) needs gust_duration_s > 0")
        return self


class GyroErrors(_Section):
    """``[imu.gyro]``: eq. (1)–(2) per axis; defaults the paper's Table I (``cosim.authorities``).
    The GM sigma is the stationary std."""

    noise_density_dps_rthz: float = Field(PAPER_TABLE_I.gyro_noise_density_dps_rthz, ge=0.0)
    gm_sigma_dph: float = Field(PAPER_TABLE_I.gyro_gm_sigma_dph, ge=0.0)
    gm_tau_s: float = Field(PAPER_TABLE_I.gyro_gm_tau_s, gt=0.0)
    bias_sigma_dph: float = Field(0.0, ge=0.0)
    scale_factor_sigma_ppm: float = Field(0.0, ge=0.0)
    misalignment_sigma_mrad: float = Field(0.0, ge=0.0)
    quantum_rad: float = Field(0.0, ge=0.0)
    saturation_dps: float | None = Field(None, gt=0.0)


class AccelErrors(_Section):
    """``[imu.accel]``: eq. (1)–(2) per axis; defaults the paper's Table I, the GM sigma its
    text's 1.2 mg (2.4 mg in the table; ``cosim.authorities``)."""

    noise_density_mg_rthz: float = Field(PAPER_TABLE_I.accel_noise_density_mg_rthz, ge=0.0)
    gm_sigma_mg: float = Field(PAPER_TEXT_ACCEL_GM_SIGMA_MG, ge=0.0)
    gm_tau_s: float = Field(PAPER_TABLE_I.accel_gm_tau_s, gt=0.0)
    bias_sigma_mg: float = Field(0.0, ge=0.0)
    scale_factor_sigma_ppm: float = Field(0.0, ge=0.0)
    misalignment_sigma_mrad: float = Field(0.0, ge=0.0)
    quantum_mps: float = Field(0.0, ge=0.0)
    saturation_g: float | None = Field(None, gt=0.0)


class ImuFault(_Section):
    """``[[imu.faults]]``: a fault injected on one axis of one sensor of one IMU.

    ``step``: constant offset ``magnitude``; ``ramp``: grows by ``magnitude`` per second;
    ``noise``: extra white noise of std ``magnitude`` per sample; ``stuck``: output frozen.
    The magnitude is ``magnitude_dph`` for a gyro, ``magnitude_mg`` for an accelerometer.
    """

    imu: int = Field(ge=0)
    sensor: Literal["gyro", "accel"]
    axis: Literal["x", "y", "z"]
    kind: Literal["step", "ramp", "stuck", "noise"]
    start_s: float = Field(ge=0.0)
    duration_s: float | None = Field(None, gt=0.0)
    magnitude_dph: float | None = None
    magnitude_mg: float | None = None

    @model_validator(mode="after")
    def _magnitude_matches_sensor(self) -> ImuFault:
        want = "magnitude_dph" if self.sensor == "gyro" else "magnitude_mg"
        other = "magnitude_mg" if self.sensor == "gyro" else "magnitude_dph"
        if getattr(self, other) is not None:
            raise ValueError(f"a {self.sensor} fault takes {want}, not {other}")
        if self.kind != "stuck" and getattr(self, want) is None:
            raise ValueError(f"a {self.kind} fault on a {self.sensor} needs {want}")
        return self


class ImuConfig(_Section):
    """``[imu]``: the IMU array — how many, how mounted, how fast, how bad."""

    count: int = Field(3, ge=1, le=12)
    mounting: str = "aligned"
    mounting_euler_deg: list[tuple[float, float, float]] | None = None
    rate_hz: float = Field(100.0, ge=10.0, le=2000.0)
    gyro: GyroErrors = GyroErrors()
    accel: AccelErrors = AccelErrors()
    faults: list[ImuFault] = []

    @field_validator("mounting")
    @classmethod
    def _known_mounting(cls, v: str) -> str:
        allowed = ("single", "aligned", "orthogonal-3", "tetrahedral", "custom")
        if v not in allowed:
            raise ValueError(f"must be one of {', '.join(allowed)}")
        return v

    @model_validator(mode="after")
    def _consistent(self) -> ImuConfig:
        rows = self.mounting_euler_deg
        if rows is not None and len(rows) != self.count:
            raise ValueError(
                f"mounting_euler_deg has {len(rows)} rows for count = {self.count} IMUs"
            )
        if self.mounting == "custom" and self.mounting_euler_deg is None:
            raise ValueError("mounting = 'custom' needs mounting_euler_deg (one row per IMU)")
        preset_count = {"single": 1, "orthogonal-3": 3}.get(self.mounting)
        if preset_count is not None and self.count != preset_count:
            raise ValueError(
                f"mounting = '{self.mounting}' has {preset_count} IMU(s), count = {self.count}"
            )
        if self.mounting == "tetrahedral" and self.count > 4:
            raise ValueError(f"mounting = 'tetrahedral' has at most 4 IMUs, count = {self.count}")
        for i, f in enumerate(self.faults):
            if f.imu >= self.count:
                raise ValueError(
                    f"faults[{i}].imu = {f.imu} does not exist: IMUs are 0..{self.count - 1}"
                )
        return self


class FusionConfig(_Section):
    """``[fusion]``: how the K IMUs are combined, and redundancy-based fault detection."""

    method: Literal["auto", "average", "least_squares"] = "auto"
    fdi: bool = True
    fdi_p_false_alarm: float = Field(1e-6, gt=0.0, lt=0.5)
    # 1 s: a 10 sigma_GM accelerometer step is caught within 1 s in >= 99 % (tests/nav)
    fdi_window_s: float = Field(1.0, gt=0.0, le=10.0)
    # parity test every interval on the window mean minus the mean of the baseline before it
    fdi_test_interval_s: float = Field(0.1, gt=0.0, le=10.0)
    fdi_baseline_s: float = Field(10.0, gt=0.0, le=600.0)

    @model_validator(mode="after")
    def _fdi_windows(self) -> FusionConfig:
        for name in ("fdi_window_s", "fdi_baseline_s"):
            n = getattr(self, name) / self.fdi_test_interval_s
            if abs(n - round(n)) > 1e-6 or round(n) < 1:
                raise ValueError(
                    f"{name} = {getattr(self, name)!r} must be a whole multiple of "
                    f"fdi_test_interval_s = {self.fdi_test_interval_s!r}"
                )
        return self


class Outage(_Section):
    """``[[gbas.outages]]``: no GBAS fix for ``duration_s`` from a time, a height or a distance."""

    start_s: float | None = Field(None, ge=0.0)
    at_height_m: float | None = Field(None, ge=0.0)
    at_distance_m: float | None = Field(None, ge=0.0)
    duration_s: float = Field(gt=0.0)

    @model_validator(mode="after")
    def _one_start(self) -> Outage:
        given = [
            k for k in ("start_s", "at_height_m", "at_distance_m") if getattr(self, k) is not None
        ]
        if len(given) != 1:
            raise ValueError("give exactly one of start_s, at_height_m, at_distance_m")
        return self


class GbasConfig(_Section):
    """``[gbas]``: ground station, airborne equipment and error model (DOMAIN.md 1)."""

    gad: Literal["A", "B", "C"] = "B"
    aad: Literal["A", "B"] = "B"
    reference_receivers: int = Field(3, ge=2, le=4)
    k_ffmd: float | None = Field(None, gt=0.0)
    k_md: float | None = Field(None, gt=0.0)
    mask_deg: float = Field(5.0, ge=0.0, le=30.0)
    update_rate_hz: float = Field(2.0, gt=0.0, le=10.0)
    sigma_vig_mm_per_km: float = Field(4.0, ge=0.0, le=25.5)
    smoothing_time_s: float = Field(100.0, gt=0.0)
    tropo_refractivity: float = Field(379.0, ge=16.0, le=781.0)
    tropo_scale_height_m: float = Field(8300.0, ge=0.0, le=25500.0)
    tropo_sigma_refractivity: float = Field(10.0, ge=0.0, le=255.0)
    constellation: str = "mops-24"
    # true error spread / broadcast σ (the broadcast σ overbounds); 0: perfect fixes (a
    # counterfactual: recorded GBAS data used as the truth)
    error_fraction: float = Field(0.7, ge=0.0, le=1.0)
    # correlation time of the true smoothed pseudorange errors (first-order Gauss-Markov); the
    # default is the 100 s carrier-smoothing constant that makes them correlated (App. B 3.6.5.1)
    error_tau_s: float = Field(100.0, gt=0.0, le=3600.0)
    reference_lat_deg: float = Field(52.319167, ge=-90.0, le=90.0)
    reference_lon_deg: float = Field(10.558889, ge=-180.0, le=180.0)
    reference_h_m: float = Field(132.0, ge=-512.0, le=6041.5)
    # the default scenario's one 10 s outage; a scenario's own [[gbas.outages]] replace it (all of
    # them: the list is not merged), and ``outages = []`` flies without one
    outages: list[Outage] = [Outage(start_s=200.0, duration_s=10.0)]
    # GBAS faults flown (ranging, ionospheric front, reference receiver): cosim.scenario_threats
    threats: list[Threat] = []


class NavigatorConfig(_Section):
    """``[navigator]``: the loosely coupled error-state EKF and its initialisation."""

    covariance_rate_hz: float = Field(10.0, gt=0.0, le=1000.0)
    output_rate_hz: float = Field(10.0, gt=0.0, le=100.0)
    gate_probability: float = Field(0.9999, gt=0.5, lt=1.0)
    init_pos_sigma_m: float = Field(1.0, ge=0.0)
    init_vel_sigma_mps: float = Field(0.1, ge=0.0)
    init_att_sigma_deg: tuple[float, float, float] = (0.05, 0.05, 0.2)
    # GBAS fix errors as the filter models them: Gauss–Markov with the 100 s carrier-smoothing
    # time (Annex 10 App. B 3.6.5.1); 0 treats the 2 Hz fixes as white (the 15-state filter)
    fix_error_tau_s: float = Field(100.0, ge=0.0, le=3600.0)
    # false: start every run at the truth (no initial errors drawn), with the same covariance
    init_errors: bool = True
    # heading aid (AHRS / magnetic heading): white errors of this σ, one measurement every
    # 1 / rate s; rate 0 = off (the paper's scenarios), must divide [imu] rate_hz
    heading_aid_rate_hz: float = Field(0.0, ge=0.0, le=100.0)
    heading_aid_sigma_deg: float = Field(2.0, gt=0.0, le=90.0)


class IntegrityConfig(_Section):
    """``[integrity]``: the protected point, the coasting protection-level method and the alert
    limits (``docs/integrity.md``)."""

    method: Literal["ekf", "analytic"] = "ekf"
    # the point whose position is protected and scored: the navigator's reference point (the
    # IMU, at the CG) or the GBAS antenna
    protected_point: Literal["cg", "antenna"] = "cg"
    # analytic method's initial conditions at the last fix: the paper's (Fig. 1: b1 ~ N(0,
    # (1e-3 m/s²)²) per accelerometer, v = 0), or the navigator's covariance at that fix
    analytic_seed: Literal["paper-literal", "ekf"] = "ekf"
    # how the analytic PL reads the IMU's σ_b1: the stationary std (cosim's IMU model) or the
    # diffusion coefficient of the paper's eq. (7) as printed
    sigma_b1_reading: Literal["stationary", "diffusion"] = "stationary"
    alert_limits: Literal["cat1", "fixed"] = "cat1"
    val_m: float = Field(10.0, gt=0.0)
    lal_m: float = Field(40.0, gt=0.0)
    # true: the paper's conventions (cosim.conventions); a key left out takes the paper's value
    paper_conventions: bool = False
    # the airborne INS monitor of the GBAS fix (cosim.nav.fix_monitor): each fix's innovation
    # against the INS prediction, and the sum over the last window_s (0: no window test), tested
    # at this false-alarm probability per test; a detection excludes GBAS for the rest of the
    # approach (exclude = false: observe only)
    ins_monitor: bool = False
    ins_monitor_test: Literal["vertical", "vertical-lateral", "chi2"] = "vertical"
    ins_monitor_p_false_alarm: float = Field(1e-7, gt=0.0, lt=0.5)
    ins_monitor_window_s: float = Field(5.0, ge=0.0, le=120.0)
    ins_monitor_exclude: bool = True


class CampaignConfiguration(_Section):
    """One IMU configuration of a campaign (``[[campaign.configurations]]``)."""

    name: str
    imu_count: int = Field(ge=1, le=12)
    mounting: str = "aligned"
    mounting_euler_deg: list[tuple[float, float, float]] | None = None  # mounting = "custom"

    @field_validator("name")
    @classmethod
    def _plain_name(cls, v: str) -> str:
        if not v or not all(c.isalnum() or c in "-_." for c in v):
            raise ValueError("must be a non-empty name of letters, digits, '-', '_' or '.'")
        return v

    @model_validator(mode="after")
    def _rows_match(self) -> CampaignConfiguration:
        rows = self.mounting_euler_deg
        if rows is not None and len(rows) != self.imu_count:
            raise ValueError(f"mounting_euler_deg has {len(rows)} rows for {self.imu_count} IMUs")
        return self


class CampaignConfig(_Section):
    """``[campaign]``: the Monte-Carlo sweep (paper section IV).

    Cells are configurations × outage durations, plus one free-inertial cell per configuration
    (one ``free_inertial_s`` outage, paper Fig. 3). The outage starts at ``outage_start_s``,
    ``outage_at_height_m`` (above the LTP), ``outage_at_distance_m`` (to go to the LTP) or at each
    of ``outage_starts_s`` (one outage per start in every run); none given: where the scenario's
    first ``[[gbas.outages]]`` starts. ``seed`` (default: ``[scenario] seed``) makes run ``i`` use
    the same random streams in every cell (common random numbers).
    """

    configurations: list[CampaignConfiguration] = [
        CampaignConfiguration(name="single", imu_count=1),
        CampaignConfiguration(name="orthogonal-3", imu_count=3),
    ]
    outage_durations_s: list[float] = [1.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0]
    outage_start_s: float | None = Field(None, ge=0.0)
    outage_at_height_m: float | None = Field(None, ge=0.0)
    outage_at_distance_m: float | None = Field(None, ge=0.0)
    outage_starts_s: list[float] | None = None
    free_inertial_s: float = Field(60.0, ge=0.0, le=600.0)  # 0: no free-inertial cell
    runs: int = Field(100, ge=1)
    chunk_runs: int = Field(250, ge=1)
    seed: int | None = Field(None, ge=0)
    # a duration counts as bridged when at least this fraction of runs keep PL ≤ AL throughout
    bridged_min_fraction: float = Field(0.95, gt=0.0, le=1.0)
    # "vertical": VPL ≤ VAL (the paper, section III and Fig. 6-7); "both": and LPL ≤ LAL
    bridged_criterion: Literal["vertical", "both"] = "vertical"
    bootstrap_samples: int = Field(2000, ge=100, le=100000)  # for the claims' 95 % intervals
    # named scenario changes run beside the baseline (cosim.conventions.COUNTERFACTUALS)
    counterfactuals: list[str] = []

    @field_validator("counterfactuals")
    @classmethod
    def _known_counterfactuals(cls, v: list[str]) -> list[str]:
        for i, name in enumerate(v):
            if name not in COUNTERFACTUAL_NAMES:
                raise ValueError(
                    f"counterfactuals[{i}] = {name!r} is not a counterfactual; allowed: "
                    f"{', '.join(COUNTERFACTUAL_NAMES)}"
                )
        if len(set(v)) != len(v):
            raise ValueError("must not repeat a counterfactual")
        return v

    @field_validator("outage_durations_s")
    @classmethod
    def _positive(cls, v: list[float]) -> list[float]:
        if not v or min(v) <= 0:
            raise ValueError("must be a non-empty list of positive durations")
        if len(set(v)) != len(v):
            raise ValueError("must not repeat a duration")
        return v

    @field_validator("outage_starts_s")
    @classmethod
    def _starts(cls, v: list[float] | None) -> list[float] | None:
        if v is not None and (not v or min(v) < 0 or sorted(v) != v or len(set(v)) != len(v)):
            raise ValueError("must be a non-empty, increasing list of start times ≥ 0 s")
        return v

    @model_validator(mode="after")
    def _one_start_and_unique_names(self) -> CampaignConfig:
        starts = ("outage_start_s", "outage_at_height_m", "outage_at_distance_m", "outage_starts_s")
        given = [k for k in starts if getattr(self, k) is not None]
        if len(given) > 1:
            raise ValueError(f"give at most one of {', '.join(starts)} (got {', '.join(given)})")
        names = [c.name for c in self.configurations]
        if not names or len(set(names)) != len(names):
            raise ValueError(f"configurations need distinct names, got {names}")
        return self


class TelemetryConfig(_Section):
    """``[telemetry]``: MAVLink identity, message rates [Hz] and signing."""

    system_id: int = Field(1, ge=1, le=255)
    component_id: int = Field(1, ge=1, le=255)
    heartbeat_hz: float = Field(1.0, ge=0.0)
    system_time_hz: float = Field(1.0, ge=0.0)
    global_position_hz: float = Field(10.0, ge=0.0)
    attitude_hz: float = Field(10.0, ge=0.0)
    attitude_quaternion_hz: float = Field(10.0, ge=0.0)
    gps_raw_hz: float = Field(2.0, ge=0.0)
    highres_imu_hz: float = Field(10.0, ge=0.0)
    estimator_status_hz: float = Field(2.0, ge=0.0)
    integrity_hz: float = Field(2.0, ge=0.0)
    signing_key_file: str | None = None
    run: int = Field(0, ge=0)

    @field_validator("*")
    @classmethod
    def _finite_rate(cls, v: Any, info: Any) -> Any:
        if info.field_name.endswith("_hz") and not (math.isfinite(v) and v <= 1000.0):
            raise ValueError("must be a rate in Hz from 0 (off) to 1000")
        return v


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
        window = self.integrity.ins_monitor_window_s * self.gbas.update_rate_hz
        if abs(window - round(window)) > 1e-6:
            raise ValueError(
                f"integrity.ins_monitor_window_s = {self.integrity.ins_monitor_window_s!r}: must "
                "be a whole multiple of the GBAS interval 1/gbas.update_rate_hz = "
                f"{1.0 / self.gbas.update_rate_hz:g} s"
            )
        return self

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


# --- loading and reporting errors ---------------------------------------------------------------


def _union_models(ann: Any) -> list[type[BaseModel]]:
    """The pydantic models an annotation holds (``X``, ``list[X]``, ``X | None``, a tagged union)."""
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return [ann]
    return [m for a in get_args(ann) for m in _union_models(a)]


def _locate(loc: tuple[Any, ...]) -> tuple[type[BaseModel] | None, str]:
    """The model that holds the field at ``loc`` and the field's path as a user writes it.

    A tagged union (``[[gbas.threats]]`` by ``kind``) puts its tag in ``loc``; the tag picks the
    model and is left out of the path.
    """
    model: Any = Scenario
    parts: list[str] = []
    candidates: list[type[BaseModel]] = []
    for i, part in enumerate(loc):
        if isinstance(part, int):
            parts.append(f"[{part}]")
            continue
        tagged = [m for m in candidates if _tag_of(m) == part]
        if tagged:
            model, candidates = tagged[0], []
            continue
        parts.append(f".{part}" if parts else str(part))
        if i == len(loc) - 1:
            break
        field = model.model_fields.get(part) if model is not None else None
        candidates = _union_models(field.annotation) if field is not None else []
        model = candidates[0] if len(candidates) == 1 else None
    return model, "".join(parts)


def _tag_of(model: type[BaseModel]) -> Any:
    field = model.model_fields.get("kind")
    args = get_args(field.annotation) if field is not None else ()
    return args[0] if len(args) == 1 else None


# [aircraft] keys that moved to the aircraft's installation.toml (issue 17)
_MOVED_TO_INSTALLATION = {
    "approach_speed_kcas": "[aircraft.installation.approach] speed_kcas",
    "flaps_norm": "[aircraft.installation.approach] flaps_norm",
    "gear_down": "[aircraft.installation.approach] gear_down",
    "stall_alpha_deg": "[aircraft.installation.approach] stall_alpha_deg",
    "flare_height_m": "[aircraft.installation.approach] flare_height_m",
    "gnss_antenna_b_m": "[aircraft.installation.gnss_antenna] location_in (structural frame)",
}


def _format_error(source: str, err: dict[str, Any]) -> str:
    loc = tuple(err["loc"])
    model, path = _locate(loc)
    msg = err["msg"].removeprefix("Value error, ")
    if err["type"] == "extra_forbidden" and loc[:1] == ("aircraft",) and len(loc) == 2:
        moved = _MOVED_TO_INSTALLATION.get(str(loc[-1]))
        if moved is not None:
            return (
                f"{source}: '{path}' is the aircraft's now (aircraft/<model>/installation.toml); "
                f"a scenario overrides it as {moved}"
            )
    if err["type"] == "extra_forbidden":
        valid = sorted(model.model_fields) if model is not None else []
        near = difflib.get_close_matches(str(loc[-1]), valid, n=1)
        hint = f"; did you mean '{near[0]}'?" if near else ""
        return f"{source}: unknown key '{path}'{hint} Valid keys here: {', '.join(valid)}"
    if err["type"] in ("union_tag_invalid", "union_tag_not_found"):
        kind = err.get("input", {}).get("kind") if isinstance(err.get("input"), dict) else None
        shown = "missing" if kind is None else f"= {kind!r}"
        return f"{source}: {path}.kind {shown}: allowed {', '.join(map(repr, THREAT_KINDS))}"
    value = err.get("input")
    shown = "" if isinstance(value, dict) else f" = {value!r}"
    return f"{source}: {path}{shown}: {msg}" if path else f"{source}: {msg}"


def _misspelt_required(errors: list[dict[str, Any]]) -> set[tuple[Any, ...]]:
    """Locations of 'field required' errors whose key is present under a misspelt name."""
    out = set()
    for e in errors:
        if e["type"] != "extra_forbidden":
            continue
        loc = tuple(e["loc"])
        model, _ = _locate(loc)
        valid = sorted(model.model_fields) if model is not None else []
        for near in difflib.get_close_matches(str(loc[-1]), valid, n=1):
            out.add((*loc[:-1], near))
    return out


def validate_scenario(data: dict[str, Any], source: str = "<scenario>") -> Scenario:
    """Validate a parsed scenario; raise :class:`InputError` naming each bad field."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        errors: list[dict[str, Any]] = [dict(e) for e in exc.errors()]
        implied = _misspelt_required(errors)  # "did you mean" already names the missing key
        lines = [
            _format_error(source, e)
            for e in errors
            if not (e["type"] == "missing" and tuple(e["loc"]) in implied)
        ]
        raise InputError("\n".join(lines)) from None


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
