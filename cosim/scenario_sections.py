"""The sections of a scenario file (``[approach]``, ``[imu]``, ``[gbas]``, ...): their keys, units,
defaults and checks. ``cosim.scenario`` assembles them into :class:`~cosim.scenario.Scenario`,
loads, validates and writes scenario files; import the sections from there.
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    TypeAdapter,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from cosim.authorities import (
    PAPER_TABLE_I,
    PAPER_TEXT_ACCEL_GM_SIGMA_MG,
)
from cosim.conventions import COUNTERFACTUAL_NAMES
from cosim.scenario_strict import check_scalar
from cosim.scenario_threats import Threat


class _Section(BaseModel):
    # every number finite: TOML's inf and nan are refused here, not deep inside a stage
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _strict_scalars(cls, v: Any, info: ValidationInfo) -> Any:
        assert info.field_name is not None
        return check_scalar(cls.model_fields[info.field_name].annotation, v)


class ApproachConfig(_Section):
    """``[approach]``: the FAS data block (Annex 10 Att. D Table D-1) of the approach flown.

    Defaults: EDVE runway 26 threshold (OurAirports runways.csv, docs/references.md) as LTP, the runway 08 end as FPAP;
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

    @model_validator(mode="after")
    def _has_a_bias(self) -> GyroErrors:
        return _need_a_bias(self, "gm_sigma_dph", "bias_sigma_dph")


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

    @model_validator(mode="after")
    def _has_a_bias(self) -> AccelErrors:
        return _need_a_bias(self, "gm_sigma_mg", "bias_sigma_mg")


def _need_a_bias(section: Any, gm: str, b0: str) -> Any:
    """The navigator's bias prior is σ of both (``cosim.nav.error_state.bias_priors``): not 0."""
    if getattr(section, gm) == 0.0 == getattr(section, b0):
        raise ValueError(f"{gm} = 0 and {b0} = 0: the navigator estimates it, one must be > 0")
    return section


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
    # IMUs away from the CG: their increments referred to it with the fused gyros' rate and
    # angular acceleration; "centripetal" leaves the ω̇ × r term out (a counterfactual)
    lever_arm: Literal["full", "centripetal"] = "full"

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
    """``[gbas]``: ground station, airborne equipment and error model (Annex 10 App. B 3.6.5)."""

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


class ThreatSweep(_Section):
    """``[[campaign.threat_sweeps]]``: one GBAS threat of ``[[gbas.threats]]``'s form, its keys
    beside ``name``, ``parameter`` and ``values`` (:attr:`threat`), with ``parameter`` swept
    over ``values`` (each value checked as a threat)."""

    model_config = ConfigDict(extra="allow", frozen=True, allow_inf_nan=False)

    name: str
    parameter: Literal["ramp_mps", "step_m", "bias_m", "gradient_mm_per_km"]
    values: list[float]

    @property
    def threat(self) -> dict[str, Any]:
        """The threat's own keys (without the swept one)."""
        return dict(self.model_extra or {})

    @field_validator("name")
    @classmethod
    def _plain_name(cls, v: str) -> str:
        return CampaignConfiguration._plain_name(v)

    @field_validator("values")
    @classmethod
    def _ascending(cls, v: list[float]) -> list[float]:
        if not v or min(v) <= 0 or sorted(v) != v or len(set(v)) != len(v):
            raise ValueError("must be a non-empty, increasing list of values > 0")
        return v

    @model_validator(mode="after")
    def _each_value_a_threat(self) -> ThreatSweep:
        if self.parameter in self.threat:
            raise ValueError(f"{self.parameter}: the swept key goes in values only")
        for i, v in enumerate(self.values):
            try:
                TypeAdapter(Threat).validate_python({**self.threat, self.parameter: v})
            except ValidationError as exc:
                err = exc.errors()[0]
                where = ".".join(str(x) for x in err["loc"][1:])
                raise ValueError(
                    f"values[{i}] = {v:g}: {where + ': ' if where else ''}{err['msg']}"
                ) from None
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
    # "outages": the paper's sweep above; "threats": each of threat_sweeps against the INS
    # monitor of the fix, off and on (cosim.study.threats; the outage keys are not used)
    study: Literal["outages", "threats"] = "outages"
    threat_sweeps: list[ThreatSweep] = []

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
        if (self.study == "threats") != bool(self.threat_sweeps):
            raise ValueError(
                "study = 'threats' needs [[campaign.threat_sweeps]]"
                if self.study == "threats"
                else "threat_sweeps are flown with study = 'threats'"
            )
        sweeps = [s.name for s in self.threat_sweeps]
        if len(set(sweeps)) != len(sweeps):
            raise ValueError(f"threat_sweeps need distinct names, got {sweeps}")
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
