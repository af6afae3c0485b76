"""``[[gbas.threats]]``: the GBAS faults a scenario flies (part of the scenario schema).

Three kinds, told apart by ``kind``; each starts at a time, a height or a distance (exactly one of
``start_s``, ``at_height_m``, ``at_distance_m``, as ``[[gbas.outages]]``) and may end (at most one
of ``end_s``, ``duration_s``; none: it lasts to the end of the scenario):

- ``kind = "ranging"``: an error in one satellite's corrected pseudorange that the ground
  station's differential correction did not remove, ``step_m`` and/or ``ramp_mps``;
- ``kind = "iono-front"``: a moving ionospheric front (a linear ramp in vertical delay on the
  350 km thin shell, ``gradient_mm_per_km`` over ``width_km``, moving at ``front_speed_mps``
  towards ``front_direction_deg``), placed on one satellite's aircraft pierce point at its start;
- ``kind = "reference-receiver"``: a bias on one of the M reference receivers' corrections of one
  satellite (the H1 hypothesis of DO-253), ``bias_m`` and/or ``ramp_mps``.

A satellite is a PRN or ``"lowest-elevation"`` / ``"highest-elevation"`` (chosen among the
satellites in the solution at the threat's first epoch). The ground station's own monitors are
not modelled: a threat is flown exactly as the scenario states it. The physics is in
:mod:`cosim.sensors.threats`; ``docs/gbas-threats.md`` gives the sources of the parameter ranges.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PlainValidator,
    model_validator,
)

from cosim.scenario_strict import check_scalar

SATELLITE_SELECTORS = ("lowest-elevation", "highest-elevation")
PRN_MAX = 63  # the largest ranging-source ID of a GPS satellite (Annex 10 App. B Table B-72)


def _satellite(v: object) -> int | str:
    """A PRN (an integer, not a bool) or one of :data:`SATELLITE_SELECTORS`."""
    if isinstance(v, str) and v in SATELLITE_SELECTORS:
        return v
    if isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= PRN_MAX:
        return v
    raise ValueError(f"must be a PRN 1..{PRN_MAX} or one of {', '.join(SATELLITE_SELECTORS)}")


SatelliteChoice = Annotated[int | str, PlainValidator(_satellite)]


class _ThreatBase(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _strict_scalars(cls, data: Any) -> Any:
        # per key, not a field validator: one on every field would take the union's tag too
        if isinstance(data, dict):
            for name, v in data.items():
                if name in cls.model_fields:
                    try:
                        check_scalar(cls.model_fields[name].annotation, v)
                    except ValueError as exc:
                        raise ValueError(f"{name} = {v!r}: {exc}") from None
        return data

    start_s: float | None = Field(None, ge=0.0)
    at_height_m: float | None = Field(None, ge=0.0)
    at_distance_m: float | None = Field(None, ge=0.0)
    end_s: float | None = Field(None, gt=0.0)
    duration_s: float | None = Field(None, gt=0.0)

    @model_validator(mode="after")
    def _one_start_at_most_one_end(self) -> _ThreatBase:
        starts = ("start_s", "at_height_m", "at_distance_m")
        given = [k for k in starts if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError("give exactly one of start_s, at_height_m, at_distance_m")
        if self.end_s is not None and self.duration_s is not None:
            raise ValueError("give at most one of end_s, duration_s")
        if self.start_s is not None and self.end_s is not None and self.end_s <= self.start_s:
            raise ValueError(
                f"end_s = {self.end_s:g} s ends before the threat starts (start_s = "
                f"{self.start_s:g} s)"
            )
        return self


class RangingThreat(_ThreatBase):
    """A ranging fault on one satellite: ``step_m + ramp_mps·(t − t_start)`` in its corrected
    pseudorange (after smoothing and the differential correction)."""

    kind: Literal["ranging"]
    satellite: SatelliteChoice
    step_m: float = 0.0
    ramp_mps: float = 0.0

    @model_validator(mode="after")
    def _has_a_size(self) -> RangingThreat:
        if self.step_m == 0.0 and self.ramp_mps == 0.0:
            raise ValueError("a ranging fault needs step_m and/or ramp_mps (non-zero)")
        return self


class IonoFrontThreat(_ThreatBase):
    """A moving ionospheric front (spatially linear semi-infinite wedge on the thin shell).

    ``gradient_mm_per_km`` is the vertical-delay gradient on the shell (a satellite at elevation θ
    sees ``F_pp(θ)`` times it in slant); the front's delay rises over ``width_km`` behind its
    leading edge and stays at the plateau beyond; each satellite's slant delay is capped at
    ``delay_cap_m``. At the threat's start the leading edge lies ``edge_offset_m`` beyond the
    aircraft's pierce point of ``satellite`` along ``front_direction_deg`` (the direction the
    front moves towards, clockwise from true north). ``smoothed``: the differential passes
    through the receivers' carrier-smoothing filter (code–carrier divergence).
    """

    kind: Literal["iono-front"]
    gradient_mm_per_km: float = Field(gt=0.0, le=5000.0)
    width_km: float = Field(200.0, gt=0.0, le=2000.0)
    front_speed_mps: float = Field(gt=0.0, le=5000.0)
    front_direction_deg: float = Field(ge=0.0, lt=360.0)
    satellite: SatelliteChoice = "lowest-elevation"
    edge_offset_m: float = Field(0.0, ge=-2.0e6, le=2.0e6)
    delay_cap_m: float = Field(50.0, gt=0.0, le=500.0)
    smoothed: bool = True


class ReferenceReceiverThreat(_ThreatBase):
    """A fault on reference receiver ``receiver`` (1..M): ``bias_m + ramp_mps·(t − t_start)``
    added to its correction of ``satellite``."""

    kind: Literal["reference-receiver"]
    receiver: int = Field(ge=1, le=4)
    satellite: SatelliteChoice
    bias_m: float = 0.0
    ramp_mps: float = 0.0

    @model_validator(mode="after")
    def _has_a_size(self) -> ReferenceReceiverThreat:
        if self.bias_m == 0.0 and self.ramp_mps == 0.0:
            raise ValueError("a reference-receiver fault needs bias_m and/or ramp_mps (non-zero)")
        return self


Threat = Annotated[
    RangingThreat | IonoFrontThreat | ReferenceReceiverThreat, Field(discriminator="kind")
]
THREAT_KINDS = ("ranging", "iono-front", "reference-receiver")


def check_threats_fit(
    threats: list[RangingThreat | IonoFrontThreat | ReferenceReceiverThreat],
    duration_s: float,
    m_receivers: int,
) -> None:
    """Raise ``ValueError`` for a timed threat outside the scenario or a receiver beyond M."""
    for i, th in enumerate(threats):
        where = f"gbas.threats[{i}]"
        if th.start_s is not None and th.start_s >= duration_s:
            raise ValueError(
                f"{where}.start_s = {th.start_s:g}: starts after scenario.duration_s = "
                f"{duration_s:g} s"
            )
        end = th.end_s
        if end is None and th.start_s is not None and th.duration_s is not None:
            end = th.start_s + th.duration_s
        if end is not None and end > duration_s:
            key = "end_s" if th.end_s is not None else "duration_s"
            raise ValueError(
                f"{where}.{key}: the threat ends at {end:g} s, after scenario.duration_s = "
                f"{duration_s:g} s"
            )
        if isinstance(th, ReferenceReceiverThreat) and th.receiver > m_receivers:
            raise ValueError(
                f"{where}.receiver = {th.receiver}: gbas.reference_receivers = {m_receivers}, "
                f"so receivers are 1..{m_receivers}"
            )
