"""The loop's records: its clock, the per-epoch recorder and the series it returns.

:class:`Clock` is the time grid of the loop (IMU samples, output epochs, GBAS epochs) and gives
the epoch times; :class:`Recorder` holds what the loop records at each output epoch of ``R`` runs;
:func:`form_series` forms the errors against the truth once for the whole batch and returns the
:class:`Series`, whose per-run fields :meth:`Series.take` and :meth:`Series.concat` select and
join. ``cosim.sim`` runs the loop.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosim import approach, geo
from cosim.flight import TruthBlock
from cosim.installed import Installed, antenna_lever_b_m
from cosim.nav.ekf import heading_lever_moments
from cosim.nav.fdi import FdiState
from cosim.nav.integrity import PL_METHODS, pl_method
from cosim.scenario import Scenario
from cosim.sensors.gbas import GbasGeometry

if TYPE_CHECKING:
    from cosim.nav.fix_monitor import FixMonitor

Array = NDArray[np.float64]

PER_RUN = {"per_run": True}  # metadata of a Series field whose first axis is the run axis
PER_RUN_MAP = {"per_run": "map"}  # ... a dict of such arrays (levels_m)


@dataclass(frozen=True)
class Clock:
    """The loop's time grid: IMU samples, output epochs and GBAS epochs, as sample indices."""

    imu_rate_hz: float
    n_samples: int  # T = duration · rate + 1
    epoch_every: int  # IMU intervals per output epoch
    gbas_every: int  # output epochs per GBAS epoch

    @classmethod
    def from_scenario(cls, sc: Scenario) -> Clock:
        rate = sc.imu.rate_hz
        per_epoch = rate / sc.navigator.output_rate_hz
        per_gbas = sc.navigator.output_rate_hz / sc.gbas.update_rate_hz
        if abs(per_epoch - round(per_epoch)) > 1e-9 or abs(per_gbas - round(per_gbas)) > 1e-9:
            raise ValueError(  # scenario.py refuses such a scenario; this is API misuse
                f"{sc.scenario.name}: imu.rate_hz = {rate:g} must be a whole multiple of "
                f"navigator.output_rate_hz = {sc.navigator.output_rate_hz:g}, and that of "
                f"gbas.update_rate_hz = {sc.gbas.update_rate_hz:g}"
            )
        return cls(
            rate, int(round(sc.scenario.duration_s * rate)) + 1, round(per_epoch), round(per_gbas)
        )

    @property
    def dt_s(self) -> float:
        return 1.0 / self.imu_rate_hz

    @property
    def epoch_samples(self) -> NDArray[np.int64]:
        """Sample index of each output epoch, from 0 to the last whole epoch."""
        return np.arange(0, self.n_samples, self.epoch_every)

    @property
    def epoch_t_s(self) -> Array:
        """Time of each output epoch [s]: its sample index times the IMU interval, as the
        truth's ``t_s`` (so the monitor, the series and the truth share one clock)."""
        return np.asarray(self.epoch_samples * self.dt_s, dtype=np.float64)

    @property
    def gbas_samples(self) -> NDArray[np.int64]:
        return self.epoch_samples[:: self.gbas_every]


@dataclass(frozen=True)
class Series:
    """What the loop records at each output epoch ``E`` for ``R`` runs (errors: estimate − truth).

    ``err_ned_m`` is the error of the navigator's reference point (the IMU, at the CG) and
    ``err_ant_ned_m`` that of the GBAS antenna (the estimate ``state + antenna_lever_arm_n_m`` of
    the navigator, ``p̂ + Ĉ l_b``, against the true one).
    ``err_vert_m`` and ``err_xtrack_m`` are those of the *protected point* (``protected_point``,
    ``[integrity]``), the ones the protection levels bound and MI is scored on: DO-253's vertical
    ``e_up + e_along·tan(GPA)`` and the error right of the FAS course.

    Fields with a leading ``(R, …)`` are per run, and so are the arrays of ``levels_m``
    (:meth:`take`, :meth:`concat` select and join runs); the others are shared by the runs.
    """

    runs: NDArray[np.int64] = field(metadata=PER_RUN)
    t_s: Array  # (E,) Clock.epoch_t_s
    lat_rad: Array = field(metadata=PER_RUN)  # (R, E)
    lon_rad: Array = field(metadata=PER_RUN)
    h_m: Array = field(metadata=PER_RUN)
    v_n_mps: Array = field(metadata=PER_RUN)  # (R, E, 3)
    euler_rad: Array = field(metadata=PER_RUN)  # (R, E, 3)
    err_ned_m: Array = field(metadata=PER_RUN)  # (R, E, 3)
    err_v_n_mps: Array = field(metadata=PER_RUN)  # (R, E, 3)
    err_xtrack_m: Array = field(metadata=PER_RUN)  # (R, E) protected point, right of the course
    err_vert_m: Array = field(metadata=PER_RUN)  # (R, E) protected point, DO-253 vertical
    err_ant_ned_m: Array = field(metadata=PER_RUN)  # (R, E, 3) the GBAS antenna
    protected_point: str  # "cg" or "antenna"
    sigma_ned_m: Array = field(metadata=PER_RUN)  # (R, E, 3) the CG (Navigator.sigma_ned_m)
    cov_ned_m2: Array = field(
        metadata=PER_RUN
    )  # (R, E, 3, 3) the CG (Navigator.position_mse_ned_m2)
    cov_ant_ned_m2: Array = field(metadata=PER_RUN)  # (R, E, 3, 3) the antenna (H P Hᵀ)
    sigma_heading_rad: Array = field(metadata=PER_RUN)  # (R, E) the navigator's heading σ (√P_ψD)
    gbas_available: NDArray[np.bool_]  # (E,) a fix was available at the last GBAS epoch
    fix_accepted: NDArray[np.bool_] = field(
        metadata=PER_RUN
    )  # (R, E) the navigator applied a fix at this epoch
    vpl_m: Array = field(metadata=PER_RUN)  # (R, E)
    lpl_m: Array = field(metadata=PER_RUN)
    val_m: Array = field(metadata=PER_RUN)  # (R, E) at the protected point's estimated position
    lal_m: Array = field(metadata=PER_RUN)
    vpl_alert: NDArray[np.bool_] = field(metadata=PER_RUN)  # (R, E)
    lpl_alert: NDArray[np.bool_] = field(metadata=PER_RUN)
    excluded_imu: NDArray[np.int64] = field(metadata=PER_RUN)  # (R, E), −1 none
    fdi_alarm_s: Array = field(metadata=PER_RUN)  # (R,) first FDI alarm time, NaN none
    # against the FAS (above the glide path, right of the course): total system error (the truth)
    # and the deviations the guidance sees from the estimate; FTE = est dev, NSE = TSE − FTE
    tse_vert_m: Array = field(metadata=PER_RUN)  # (R, E)
    tse_xtrack_m: Array = field(metadata=PER_RUN)
    est_dev_vert_m: Array = field(metadata=PER_RUN)  # (R, E)
    est_dev_xtrack_m: Array = field(metadata=PER_RUN)
    # every coasting-PL method (cosim.nav.integrity.PL_METHODS), the chosen one included
    method: str
    levels_m: dict[str, tuple[Array, Array]] = field(
        metadata=PER_RUN_MAP
    )  # method -> (vpl (R, E), lpl (R, E))
    # the airborne INS monitor of the GBAS fix ([integrity] ins_monitor): per epoch the fix was
    # there and kept out, the test ratios (statistic / threshold, NaN where not tested); per run
    # the first alarm [s] and the counts of tests and alarms (per fix, window)
    fix_excluded: NDArray[np.bool_] = field(metadata=PER_RUN)  # (R, E)
    fix_test_ratio: Array = field(metadata=PER_RUN)  # (R, E)
    window_test_ratio: Array = field(metadata=PER_RUN)  # (R, E)
    ins_detect_s: Array = field(metadata=PER_RUN)  # (R,)
    ins_tests: NDArray[np.int64] = field(
        metadata=PER_RUN
    )  # (R, 4): tests, alarms, window tests, window alarms
    gbas: GbasGeometry  # at the J GBAS epochs, shared by the runs
    gbas_err_ned_m: Array = field(
        metadata=PER_RUN
    )  # (R, J, 3) fix − truth antenna, NaN where no fix
    heading_aid: bool = False  # the navigator had a heading aid

    def take(self, idx: ArrayLike | slice) -> Series:
        """The runs at positions ``idx`` (an index array or slice over the run axis)."""
        i = idx if isinstance(idx, slice) else np.asarray(idx)
        taken: dict[str, Any] = {f.name: getattr(self, f.name)[i] for f in _PER_RUN_FIELDS}
        taken["levels_m"] = {m: (v[i], l_[i]) for m, (v, l_) in self.levels_m.items()}
        return replace(self, **taken)

    @classmethod
    def concat(cls, parts: list[Series]) -> Series:
        """The runs of ``parts`` one after the other (the shared fields are the first part's)."""
        if not parts:
            raise ValueError("Series.concat: no parts")
        joined: dict[str, Any] = {
            f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in _PER_RUN_FIELDS
        }
        joined["levels_m"] = {
            m: (
                np.concatenate([p.levels_m[m][0] for p in parts]),
                np.concatenate([p.levels_m[m][1] for p in parts]),
            )
            for m in parts[0].levels_m
        }
        return replace(parts[0], **joined)


_PER_RUN_FIELDS = tuple(f for f in fields(Series) if f.metadata.get("per_run") is True)


@dataclass(frozen=True)
class GbasFixes:
    """The GBAS output of a batch: geometry shared by the runs, fixes per run ``(R, J)``."""

    geometry: GbasGeometry
    err_ned_m: Array  # (R, J, 3), NaN where unavailable
    lat_rad: Array  # (R, J)
    lon_rad: Array
    h_m: Array


class Recorder:
    """Preallocated per-epoch records of the batch (errors are formed after the loop)."""

    def __init__(self, n_runs: int, E: int) -> None:
        self.lat, self.lon, self.h = (
            np.empty((n_runs, E)),
            np.empty((n_runs, E)),
            np.empty((n_runs, E)),
        )
        self.v, self.q, self.sigma = (
            np.empty((n_runs, E, 3)),
            np.empty((n_runs, E, 4)),
            np.empty((n_runs, E, 3)),
        )
        self.sigma_heading = np.empty((n_runs, E))
        self.cov, self.cov_ant = np.empty((n_runs, E, 3, 3)), np.empty((n_runs, E, 3, 3))
        self.vpl, self.lpl = np.empty((n_runs, E)), np.empty((n_runs, E))
        self.levels = np.empty((n_runs, E, len(PL_METHODS), 2))
        self.vpl_alert, self.lpl_alert = np.empty((n_runs, E), bool), np.empty((n_runs, E), bool)
        self.val, self.lal = np.empty((n_runs, E)), np.empty((n_runs, E))
        self.accepted = np.zeros((n_runs, E), bool)
        self.excluded = np.full((n_runs, E), -1, np.int64)
        self.fdi_alarm = np.zeros((n_runs, E), bool)
        self.fix_excluded = np.zeros((n_runs, E), bool)
        self.fix_ratio, self.window_ratio = (
            np.full((n_runs, E), np.nan),
            np.full((n_runs, E), np.nan),
        )

    def put_fdi(self, e: int, fdi: FdiState) -> None:
        """The IMU the FDI isolated by epoch ``e`` and whether it alarmed in the epoch's block."""
        self.excluded[:, e], self.fdi_alarm[:, e] = fdi.isolated_imu, fdi.alarm

    def fdi_alarm_s(self, t_s: Array) -> Array:
        """(R,) the time of each run's first FDI alarm (``t_s (E,)`` the epochs'), NaN: none."""
        first = np.argmax(self.fdi_alarm, axis=1)
        return np.where(self.fdi_alarm.any(axis=1), t_s[first], np.nan)

    def put_epochs(
        self,
        e: slice,
        state: tuple[Array, Array, Array, Array, Array],
        covariances: tuple[Array, Array, Array],
        levels: tuple[Array, NDArray[np.bool_], str],
        alert_limits: tuple[Array, Array],
    ) -> None:
        """Epochs ``e`` (``N`` of them), each input with a leading epoch axis: the CG estimate
        ``(lat, lon, h (N, R), v (N, R, 3), q (N, R, 4))``; ``(its MSE (N, R, 3, 3), σ_ψ (N, R),
        the antenna covariance (N, R, 3, 3))``; the monitor's ``(pl (N, R, 3, 2), alerts (N, R,
        2), the chosen method)``; ``(VAL, LAL)`` (N, R)."""
        lat, lon, h, v, q = (np.swapaxes(x, 0, 1) for x in state)
        self.lat[:, e], self.lon[:, e], self.h[:, e], self.v[:, e], self.q[:, e] = lat, lon, h, v, q
        cov, sigma_heading, cov_ant = (np.swapaxes(x, 0, 1) for x in covariances)
        self.cov[:, e], self.sigma_heading[:, e], self.cov_ant[:, e] = cov, sigma_heading, cov_ant
        self.sigma[:, e] = np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1))
        pl, alert = np.swapaxes(levels[0], 0, 1), np.swapaxes(levels[1], 0, 1)
        m = PL_METHODS.index(levels[2])
        self.vpl[:, e], self.lpl[:, e] = pl[:, :, m, 0], pl[:, :, m, 1]
        self.levels[:, e] = pl
        self.vpl_alert[:, e], self.lpl_alert[:, e] = alert[..., 0], alert[..., 1]
        self.val[:, e], self.lal[:, e] = alert_limits[0].T, alert_limits[1].T


def form_series(
    sc: Scenario,
    truth: TruthBlock,
    clock: Clock,
    runs: NDArray[np.int64],
    rec: Recorder,
    fixes: GbasFixes,
    fm: FixMonitor | None = None,
) -> Series:
    """Errors against the truth, formed once for the whole batch."""
    g = fixes.geometry
    idx = clock.epoch_samples
    ecef = geo.lla_to_ecef(rec.lat, rec.lon, rec.h)  # the estimate, once for both frames
    err_ned = geo.ecef_to_ned(ecef, truth.lat_rad[idx], truth.lon_rad[idx], truth.h_m[idx])
    fas = approach.Fas.from_config(sc.approach)
    dev_true = approach.deviations(fas, truth.lat_rad[idx], truth.lon_rad[idx], truth.h_m[idx])
    r_ltp_n = geo.ecef_to_ned(ecef, fas.ltp_lat_rad, fas.ltp_lon_rad, fas.ltp_h_m)
    r_a = r_ltp_n @ approach.approach_to_ned_matrix(fas)  # approach.lla_to_approach
    est_dev_vert, est_dev_xtrack = approach.linear_deviations_m(fas, r_a)
    course = fas.course_rad
    u_right = np.array([-np.sin(course), np.cos(course), 0.0])
    u_along = np.array([np.cos(course), np.sin(course), 0.0])
    w_vert = np.array([0.0, 0.0, -1.0]) + np.tan(fas.gpa_rad) * u_along  # DO-253 s_vert
    # the antenna's lever arm at each epoch (the CG moves as fuel burns); the navigator's antenna
    # is its CG plus the lever arm's conditional mean l̄ = Ĉ l_b − (1 − c̄) (Ĉ l_b)_h
    # (ekf.lever_arm_mean), so the antenna error is the CG error plus l̄ − C l_b
    lever = antenna_lever_b_m(
        Installed.from_scenario(sc).antenna_structural_m, truth.cg_structural_m[idx]
    )
    C_nb = geo.quat_to_dcm(rec.q)  # the estimate's attitude, for l̂ and the Euler angles
    l_hat = (C_nb @ lever[..., None])[..., 0]
    c_bar = heading_lever_moments(rec.sigma_heading**2)[0]
    l_hat[..., :2] *= c_bar[..., None]
    dl = l_hat - (geo.quat_to_dcm(truth.q_nb[idx]) @ lever[..., None])[..., 0]
    err_ant = err_ned + dl
    point = sc.integrity.protected_point
    err_p = err_ned if point == "cg" else err_ant
    gbas_avail = np.repeat(g.available, clock.gbas_every)[: idx.size]
    chosen = pl_method(sc.integrity.method, sc.integrity.analytic_seed)
    levels = {m: (rec.levels[:, :, i, 0], rec.levels[:, :, i, 1]) for i, m in enumerate(PL_METHODS)}
    return Series(
        runs=runs,
        t_s=clock.epoch_t_s,
        lat_rad=rec.lat,
        lon_rad=rec.lon,
        h_m=rec.h,
        v_n_mps=rec.v,
        euler_rad=np.stack(geo.dcm_to_euler(C_nb), axis=-1),  # geo.quat_to_euler of rec.q
        err_ned_m=err_ned,
        err_v_n_mps=rec.v - truth.v_n_mps[idx],
        err_xtrack_m=err_p @ u_right,
        err_vert_m=err_p @ w_vert,
        err_ant_ned_m=err_ant,
        protected_point=point,
        sigma_ned_m=rec.sigma,
        cov_ned_m2=rec.cov,
        cov_ant_ned_m2=rec.cov_ant,
        sigma_heading_rad=rec.sigma_heading,
        gbas_available=gbas_avail,
        fix_accepted=rec.accepted,
        vpl_m=rec.vpl,
        lpl_m=rec.lpl,
        val_m=rec.val,
        lal_m=rec.lal,
        vpl_alert=rec.vpl_alert,
        lpl_alert=rec.lpl_alert,
        excluded_imu=rec.excluded,
        fdi_alarm_s=rec.fdi_alarm_s(clock.epoch_t_s),
        tse_vert_m=np.broadcast_to(dev_true.vert_dev_m, rec.lat.shape).copy(),
        tse_xtrack_m=np.broadcast_to(dev_true.xtrack_dev_m, rec.lat.shape).copy(),
        est_dev_vert_m=est_dev_vert,
        est_dev_xtrack_m=est_dev_xtrack,
        method=chosen,
        levels_m=levels,
        fix_excluded=rec.fix_excluded,
        fix_test_ratio=rec.fix_ratio,
        window_test_ratio=rec.window_ratio,
        ins_detect_s=(np.full(runs.size, np.nan) if fm is None else fm.detect_s.copy()),
        ins_tests=(np.zeros((runs.size, 4), np.int64) if fm is None else fm.counts()),
        gbas=fixes.geometry,
        gbas_err_ned_m=fixes.err_ned_m,
        heading_aid=sc.navigator.heading_aid_rate_hz > 0.0,
    )
