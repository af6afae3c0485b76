"""The paper's conventions and the counterfactual experiments that explain its numbers.

Grosch, Belabbas & Meurer (NAVITEC 2010) leave several choices implicit. cosim's defaults are
the realistic ones (the IMU's Gauss–Markov σ is its stationary standard deviation, the navigator's
own covariance bounds the coast, CAT I limits scaled with height, today's GAD B / AAD B). The
paper's conventions, as far as they can be inferred from its text, are collected here **once**:
``[integrity] paper_conventions = true`` applies them (a key left out takes the paper's value; a
key that contradicts one is refused), and the counterfactual ``paper-conventions`` applies the
same table inside a campaign. Each entry names where in the paper it comes from; the two that are
assumptions (not stated in the paper) say so. ``docs/paper-conventions.md`` explains them.

A counterfactual is a named, single-purpose change of the scenario, run beside the baseline in
the same campaign (``[campaign] counterfactuals = [...]``, common random numbers) so that the
difference it makes to each claim is measured, not argued.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

from cosim.authorities import PAPER_TABLE_I, PAPER_TEXT_ACCEL_GM_SIGMA_MG


@dataclass(frozen=True)
class Convention:
    """One key of the scenario as the paper sets it: ``path`` (section, …, key), its value, and
    where it comes from."""

    path: tuple[str, ...]
    value: Any
    source: str

    @property
    def key(self) -> str:
        return ".".join(self.path)


PAPER_CONVENTIONS: tuple[Convention, ...] = (
    Convention(("imu", "mounting"), "aligned", "section II.B: three identical, orthogonally mounted IMUs"),
    Convention(("imu", "accel", "gm_sigma_mg"), PAPER_TABLE_I.accel_gm_sigma_mg, "Table I: σ_b1 = 2.4e-3 g (its text says 1.2 mg)"),
    Convention(("integrity", "method"), "analytic", "eq. (5): the INS protection level of the diffusion model"),
    Convention(("integrity", "analytic_seed"), "paper-literal", "Fig. 1–2: b1(0) ~ N(0, (1e-3 m/s²)²), v(0) = 0"),
    Convention(("integrity", "sigma_b1_reading"), "diffusion", "eq. (7) as printed: σ_b1 multiplies dB"),
    Convention(("integrity", "alert_limits"), "fixed", "section IV.C, Fig. 6–7: one CAT I alert level per axis"),
    Convention(("integrity", "val_m"), 10.0, "CAT I FASVAL 10 m (Annex 10 App. B Table B-68)"),
    Convention(("integrity", "lal_m"), 40.0, "CAT I FASLAL 40 m (Annex 10 App. B Table B-69)"),
    Convention(("gbas", "gad"), "A", "assumption: σ_vert of the 2009 recorded data ≥ 0.58 m; GAD A gives ≈ 0.75 m"),
    Convention(("gbas", "aad"), "A", "assumption: a 2009 airborne receiver, AAD A"),
    Convention(("campaign", "bridged_criterion"), "vertical", "section III: only the VPL is considered"),
)  # fmt: skip


def _get(data: dict[str, Any], path: tuple[str, ...]) -> tuple[bool, Any]:
    node: Any = data
    for p in path:
        if not isinstance(node, dict) or p not in node:
            return False, None
        node = node[p]
    return True, node


def _set(data: dict[str, Any], path: tuple[str, ...], value: Any) -> None:
    node = data
    for p in path[:-1]:
        node = node.setdefault(p, {})
    node[path[-1]] = value


def _same(a: Any, b: Any) -> bool:
    if isinstance(b, float) and isinstance(a, int | float) and not isinstance(a, bool):
        return float(a) == b
    return bool(a == b)


def apply_paper_conventions(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` (a raw scenario mapping) with every key of :data:`PAPER_CONVENTIONS` left out
    set to the paper's value; raises ``ValueError`` naming the first key that contradicts one."""
    out = copy.deepcopy(data)
    for c in PAPER_CONVENTIONS:
        present, value = _get(out, c.path)
        if present and not _same(value, c.value):
            raise ValueError(
                f"integrity.paper_conventions = true, but {c.key} = {value!r} contradicts the "
                f"paper's {c.value!r} ({c.source}); allowed: {c.value!r}, or leave the key out"
            )
        if not present:
            _set(out, c.path, c.value)
    return out


def paper_overrides() -> dict[str, Any]:
    """The paper's conventions as nested scenario updates (``Scenario.with_updates``)."""
    out: dict[str, Any] = {}
    for c in PAPER_CONVENTIONS:
        _set(out, c.path, c.value)
    _set(out, ("integrity", "paper_conventions"), True)
    return out


@dataclass(frozen=True)
class Counterfactual:
    """A named change of the scenario and what it tests."""

    name: str
    description: str
    updates: dict[str, Any]


def _cf(name: str, description: str, updates: dict[str, Any]) -> Counterfactual:
    return Counterfactual(name, description, updates)


COUNTERFACTUALS: dict[str, Counterfactual] = {
    c.name: c
    for c in (
        _cf(
            "paper-conventions",
            "every convention of the paper at once (Table I 2.4 mg, eq. (5) PL seeded as Fig. 1, "
            "eq. (7) diffusion σ_b1, fixed 10 m VAL, GAD A / AAD A)",
            paper_overrides(),
        ),
        _cf(
            "perfect-gbas",
            "GBAS fixes without error (broadcast σ unchanged): recorded GBAS data as the truth",
            {"gbas": {"error_fraction": 0.0}},
        ),
        _cf(
            "no-lever-arm",
            "the GBAS antenna at the CG, where the IMUs are (no lever arm to rotate with the "
            "heading error)",
            {"aircraft": {"antenna_at_cg": True}},
        ),
        _cf(
            "no-alignment-error",
            "the navigator starts at the truth (no initial position, velocity, attitude error)",
            {"navigator": {"init_errors": False}},
        ),
        _cf(
            "diffusion-sigma-b1",
            "the analytic PL reads σ_b1 as eq. (7)'s diffusion coefficient",
            {"integrity": {"sigma_b1_reading": "diffusion"}},
        ),
        _cf(
            "stationary-sigma-b1",
            "the analytic PL reads σ_b1 as the stationary standard deviation",
            {"integrity": {"sigma_b1_reading": "stationary"}},
        ),
        _cf(
            "fixed-val",
            "one CAT I alert level per axis: VAL 10 m, LAL 40 m at every height",
            {"integrity": {"alert_limits": "fixed", "val_m": 10.0, "lal_m": 40.0}},
        ),
        _cf(
            "scaled-val",
            "CAT I alert limits scaled with height and distance (Annex 10 Tables B-68/B-69)",
            {"integrity": {"alert_limits": "cat1"}},
        ),
        _cf(
            "table-i-accel",
            "the accelerometer Gauss–Markov σ of the paper's Table I (2.4 mg)",
            {"imu": {"accel": {"gm_sigma_mg": PAPER_TABLE_I.accel_gm_sigma_mg}}},
        ),
        _cf(
            "text-accel",
            "the accelerometer Gauss–Markov σ of the paper's text (1.2 mg)",
            {"imu": {"accel": {"gm_sigma_mg": PAPER_TEXT_ACCEL_GM_SIGMA_MG}}},
        ),
        _cf(
            "paper-pl",
            "the paper's eq. (5) PL with its literal seed instead of the navigator's covariance",
            {"integrity": {"method": "analytic", "analytic_seed": "paper-literal"}},
        ),
        _cf(
            "ekf-pl",
            "the protection level from the navigator's own covariance (method ekf)",
            {"integrity": {"method": "ekf"}},
        ),
        _cf(
            "paper-gbas",
            "first-generation GBAS accuracy (GAD A, AAD A: σ_vert ≈ 0.75 m)",
            {"gbas": {"gad": "A", "aad": "A"}},
        ),
        _cf(
            "nominal-gbas",
            "today's GBAS accuracy (GAD B, AAD B: σ_vert ≈ 0.50 m)",
            {"gbas": {"gad": "B", "aad": "B"}},
        ),
        _cf(
            "heading-aid",
            "an AHRS heading aid (2° at 1 Hz)",
            {"navigator": {"heading_aid_rate_hz": 1.0, "heading_aid_sigma_deg": 2.0}},
        ),
    )
}
COUNTERFACTUAL_NAMES = tuple(COUNTERFACTUALS)
BASELINE = "baseline"  # the variant of the campaign's own scenario
