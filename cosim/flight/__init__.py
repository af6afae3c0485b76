"""cosim.flight — JSBSim flies the scenario's approach and records the truth (docs/truth.md).

Public API (the sim loop and the command line call these):

- :class:`Flight` ``(scenario, position_source=None)``: ``advance(n_samples) -> TruthBlock``,
  ``done``; :data:`PositionSource` ``(t_s, lat_rad, lon_rad, h_m) -> (lat_rad, lon_rad, h_m)``;
- :func:`fly` ``(scenario, progress=False) -> Truth``: the whole approach;
- :func:`cached_truth` ``(scenario, cache_dir) -> Truth``: flown once per flight-relevant fields;
- :class:`Truth`, :class:`TruthBlock`, :func:`truth_to_table`, :func:`truth_from_table`;
- :func:`plot_profile` ``(truth, fas, path)``: vertical profile and ground track against the FAS;
- :func:`increments_at` ``(truth, location_structural_m) -> (K, T, 3)``: the true velocity
  increments of IMUs anywhere on the airframe (the lever-arm relation), :func:`specific_force_at`;
- :class:`FlightEnvelopeError` (an :class:`~cosim.errors.InputError`, exit status 2).
"""

from cosim.flight.cache import cached_truth, flight_key
from cosim.flight.flight import Flight, FlightEnvelopeError, PositionSource, fly
from cosim.flight.rigid_body import increments_at, specific_force_at
from cosim.flight.truth import (
    TRUTH_COLUMNS,
    Truth,
    TruthBlock,
    concat_blocks,
    truth_from_table,
    truth_to_table,
)

__all__ = [
    "TRUTH_COLUMNS",
    "Flight",
    "FlightEnvelopeError",
    "PositionSource",
    "Truth",
    "TruthBlock",
    "cached_truth",
    "concat_blocks",
    "flight_key",
    "fly",
    "increments_at",
    "plot_profile",
    "specific_force_at",
    "truth_from_table",
    "truth_to_table",
]


def __getattr__(name: str) -> object:
    """``plot_profile`` on first use: matplotlib costs more than a short run, and ``cosim run``
    draws no figure (``cosim report`` does)."""
    if name == "plot_profile":
        from cosim.flight.plot import plot_profile

        return plot_profile
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
