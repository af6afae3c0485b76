"""The airborne INS monitor of the GBAS fix: each fix tested against the INS prediction.

GBAS's protection levels bound the fix only under the fault hypotheses DO-253 covers (H0, H1).
A fault the ground station misses, such as an ionospheric front or a ranging fault, leaves the
fix in place and wrong. The redundant INS is an independent reference for that fix:

- **Innovation test.** At every GBAS epoch the fix is compared with the navigator's prediction,
  ``ν = fix − (p̂ + l_n + ê)``, before it is used. The covariance is the filter's own
  ``S = H P Hᵀ + R`` (:meth:`cosim.nav.navigator.Navigator.predict_fix`). The test has a
  stated false-alarm probability ``p_FA`` per test:

  - ``"vertical"``: ``|a_vᵀν| / sqrt(a_vᵀ S a_v) > Φ⁻¹(1 − p_FA/2)``, with ``a_v`` the DO-253
    vertical (up plus tan(GPA) times along-track, Annex 10 App. B 3.6.5.5.1.1);
  - ``"vertical-lateral"``: the vertical test and the lateral one (right of the course), each
    at ``p_FA/2`` (a Bonferroni split, so together they stay within ``p_FA``). The default is
    ``"vertical"``. The lateral innovations are correlated over seconds through the nearly
    unobservable heading (lever arm). Their window sums alarm about 1.3 times as often as
    stated (K = 3, 200 runs at p = 1e-3, errors as broadcast), while the vertical ones keep
    the stated rate;
  - ``"chi2"``: ``νᵀ S⁻¹ ν > χ²₃(1 − p_FA)``.

- **Window test** (``window_s`` > 0). A filter that takes a fix every 0.5 s follows a slowly
  growing fault: a ramp's innovations stay small while the filter absorbs it into its velocity
  and bias states. A ramp's onset still leaves a run of innovations of one sign while it is
  being absorbed (a few seconds for a MEMS INS). The sum of the last ``N = window_s × rate``
  normalised innovations, ``Σ z_k / √N``, is N(0, 1) under H0, because the innovations of a
  consistent Kalman filter are white. It is tested at the same ``p_FA`` (``"chi2"``: ``Σ NIS``
  against χ²₃ₙ). How long the filter takes to absorb the ramp, and so how large the sum grows,
  depends on the INS's own error: this is where the K IMUs matter.

- **On detection** (``exclude``): the fix is not used, and neither is any later fix. A GBAS
  fault detected on final ends the use of GBAS for the approach. The navigator coasts on the
  INS and the integrity monitor switches to its coasting protection level, which alerts when it
  exceeds the alert limit. With ``exclude = false`` the monitor only observes (the false-alarm
  calibration).

The continuity budget sets ``p_FA``. The default is 1e-7 per test. At 2 Hz with both tests that
is 60 tests per 15 s, ≤ 6e-6 per 15 s by the union bound (less, because successive window sums
overlap). That is inside the CAT I continuity risk of 8e-6 per 15 s (Annex 10 Table 3.7.2.4-1
[R]).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import chdtri, ndtri

from cosim.approach import Fas

if TYPE_CHECKING:
    from cosim.scenario import Scenario

Array = NDArray[np.float64]


class FixTest(StrEnum):
    """The statistic each fix is tested with."""

    VERTICAL = "vertical"
    VERTICAL_LATERAL = "vertical-lateral"
    CHI2 = "chi2"


def approach_directions(course_rad: float, gpa_rad: float) -> tuple[Array, Array]:
    """``(a_v, a_l)`` in NED: the DO-253 vertical ``e_up + tan(GPA)·e_along`` and right of course.

    ``a_vᵀ e_n`` is the vertical error whose σ is σ_vert (``s_vert = s_v + s_x·tan(GPA)``);
    ``a_lᵀ e_n`` the cross-track error, positive right of the FAS course.
    """
    c, s, tg = np.cos(course_rad), np.sin(course_rad), np.tan(gpa_rad)
    return np.array([tg * c, tg * s, -1.0]), np.array([-s, c, 0.0])


def threshold_for(test: FixTest, p_false_alarm: float) -> float:
    """The threshold of one test at ``p_false_alarm``: ``|z|`` for the axis tests, NIS for χ²."""
    if test is FixTest.CHI2:
        return float(chdtri(3, p_false_alarm))  # χ²₃ survival inverted (chi2.isf)
    per_axis = p_false_alarm if test is FixTest.VERTICAL else p_false_alarm / 2.0
    return float(-ndtri(per_axis / 2.0))  # two-sided (norm.isf)


def axis_statistic(nu_ned_m: ArrayLike, S_ned_m2: ArrayLike, a_n: ArrayLike) -> Array:
    """``aᵀν / sqrt(aᵀ S a)``: the innovation along ``a`` in its σ's, ``(R,)``, N(0, 1) under H0."""
    nu, S, a = (np.asarray(x, dtype=np.float64) for x in (nu_ned_m, S_ned_m2, a_n))
    num = nu[:, 0] * a[0] + nu[:, 1] * a[1] + nu[:, 2] * a[2]
    var = sum(a[i] * a[j] * S[:, i, j] for i in range(3) for j in range(3))
    return num / np.sqrt(var)


def nis(nu_ned_m: ArrayLike, S_ned_m2: ArrayLike) -> Array:
    """``νᵀ S⁻¹ ν`` per run, ``(R,)`` (NaN where ν is NaN)."""
    nu, S = np.asarray(nu_ned_m, dtype=np.float64), np.asarray(S_ned_m2, dtype=np.float64)
    ok = np.isfinite(nu).all(axis=1)
    out = np.full(nu.shape[0], np.nan)
    if ok.any():
        out[ok] = np.einsum("ri,ri->r", nu[ok], np.linalg.solve(S[ok], nu[ok][..., None])[..., 0])
    return out


@dataclass(frozen=True)
class FixMonitorParams:
    """``[integrity] ins_monitor_*``: the test, its false-alarm probability per test, the
    window of the window test (epochs, 0 = none), whether a detection excludes, and the approach
    geometry."""

    test: FixTest
    p_false_alarm: float
    window_epochs: int
    exclude: bool
    course_rad: float
    gpa_rad: float

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> FixMonitorParams:
        """From ``[integrity] ins_monitor_*``, ``[gbas] update_rate_hz`` and ``[approach]``."""
        g = scenario.integrity
        fas = Fas.from_config(scenario.approach)
        return cls(
            FixTest(g.ins_monitor_test),
            float(g.ins_monitor_p_false_alarm),
            int(round(g.ins_monitor_window_s * scenario.gbas.update_rate_hz)),
            bool(g.ins_monitor_exclude),
            fas.course_rad,
            fas.gpa_rad,
        )

    @property
    def threshold(self) -> float:
        """Of the per-fix test (:func:`threshold_for`)."""
        return threshold_for(self.test, self.p_false_alarm)

    @property
    def window_threshold(self) -> float:
        """Of the window test: as the per-fix one on ``Σz/√N``; ``χ²₃ₙ`` for ``Σ NIS``."""
        if self.test is FixTest.CHI2:
            return float(chdtri(3 * self.window_epochs, self.p_false_alarm))
        return self.threshold


@dataclass(frozen=True)
class FixTestResult:
    """One test of ``R`` fixes against their predictions: the innovation along the vertical and
    the lateral in its σ's, ``z_vert, z_lat (R,)``, and the ``nis (R,)`` (NaN: no fix)."""

    z_vert: Array
    z_lat: Array
    nis: Array


def fix_statistics(
    params: FixMonitorParams, nu_ned_m: ArrayLike, S_ned_m2: ArrayLike
) -> FixTestResult:
    """The statistics of each run's fix against its prediction (NaN ν: no fix)."""
    a_v, a_l = approach_directions(params.course_rad, params.gpa_rad)
    return FixTestResult(
        axis_statistic(nu_ned_m, S_ned_m2, a_v),
        axis_statistic(nu_ned_m, S_ned_m2, a_l),
        nis(nu_ned_m, S_ned_m2),
    )


def _ratio(test: FixTest, z_v: Array, z_l: Array, q: Array, threshold: float) -> Array:
    """Statistic / threshold of one test from its axis statistics or its NIS."""
    if test is FixTest.VERTICAL:
        return np.abs(z_v) / threshold
    if test is FixTest.VERTICAL_LATERAL:
        return np.fmax(np.abs(z_v), np.abs(z_l)) / threshold
    return q / threshold


@dataclass(frozen=True)
class MonitorEpoch:
    """The monitor at one GBAS epoch, ``R`` runs: ``use (R,)`` the fix may be used (there is one,
    and the monitor does not exclude it); ``alarm (R,)`` a test failed now; ``excluded (R,)`` a
    fix was there and the monitor kept it out; ``ratio, window_ratio (R,)`` the tests'
    statistic / threshold (> 1 alarms; NaN where not tested)."""

    use: NDArray[np.bool_]
    alarm: NDArray[np.bool_]
    excluded: NDArray[np.bool_]
    ratio: Array
    window_ratio: Array


class FixMonitor:
    """The per-run state of the monitor: the window, the first alarm, the latch, the counts.

    Attributes (all ``(R,)``): ``detect_s`` time of the first alarm (NaN none); ``latched`` GBAS
    excluded for the rest of the approach; ``tests``, ``alarms``, ``window_tests``,
    ``window_alarms`` the counts of each test (the false-alarm rate).
    """

    def __init__(self, params: FixMonitorParams, runs: int) -> None:
        self.params = params
        n = max(params.window_epochs, 1)
        self._window = np.full((3, runs, n), np.nan)  # z_vert, z_lat, NIS of the last n tests
        self._slot = 0
        self.detect_s = np.full(runs, np.nan)
        self.latched = np.zeros(runs, dtype=bool)
        self.tests, self.alarms = np.zeros(runs, np.int64), np.zeros(runs, np.int64)
        self.window_tests = np.zeros(runs, np.int64)
        self.window_alarms = np.zeros(runs, np.int64)

    def step(self, t_s: float, fix: NDArray[np.bool_], res: FixTestResult) -> MonitorEpoch:
        """Test this epoch's fixes (``fix (R,)``: a fix exists) and decide which may be used."""
        p = self.params
        ratio = _ratio(p.test, res.z_vert, res.z_lat, res.nis, p.threshold)
        w_ratio = np.full(fix.shape, np.nan)
        N = p.window_epochs
        if N > 0:
            self._window[:, :, self._slot] = res.z_vert, res.z_lat, res.nis
            self._slot = (self._slot + 1) % N
            full = np.isfinite(self._window).all(axis=(0, 2))
            sums = self._window.sum(axis=2)  # in slot order: the same sum whatever the batch
            w = _ratio(
                p.test, sums[0] / np.sqrt(N), sums[1] / np.sqrt(N), sums[2], p.window_threshold
            )
            w_ratio = np.where(full, w, np.nan)
        tested, w_tested = fix & np.isfinite(ratio), fix & np.isfinite(w_ratio)
        with np.errstate(invalid="ignore"):
            a_fix, a_win = tested & (ratio > 1.0), w_tested & (w_ratio > 1.0)
        self.tests += tested
        self.alarms += a_fix
        self.window_tests += w_tested
        self.window_alarms += a_win
        alarm = a_fix | a_win
        self.detect_s[alarm & np.isnan(self.detect_s)] = t_s
        if p.exclude:
            self.latched |= alarm
        use = fix & ~self.latched
        return MonitorEpoch(use, alarm, fix & ~use, ratio, w_ratio)

    def counts(self) -> NDArray[np.int64]:
        """``(R, 4)``: tests, alarms, window tests, window alarms."""
        return np.stack([self.tests, self.alarms, self.window_tests, self.window_alarms], axis=1)
