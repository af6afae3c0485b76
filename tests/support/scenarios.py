"""Shipped scenarios squeezed into a few simulated seconds with their events kept."""

from __future__ import annotations

from typing import Any

from cosim.scenario import Scenario


def squeezed(sc: Scenario, duration_s: float, campaign: dict[str, Any] | None = None) -> Scenario:
    """The scenario's first ``duration_s`` seconds with its events moved inside them: each GBAS
    outage 0.5 s long from 1 s on (0.6 s apart), each IMU fault and GBAS threat from 1.5 s (at
    most 2 s long); ``campaign`` (if given) replaces keys of ``[campaign]``."""
    outages = [{"start_s": 1.0 + 0.6 * i, "duration_s": 0.5} for i in range(len(sc.gbas.outages))]
    faults = [
        {
            **f.model_dump(),
            "start_s": 1.5,
            "duration_s": None if f.duration_s is None else min(f.duration_s, 2.0),
        }
        for f in sc.imu.faults
    ]
    threats = [
        {
            **{
                k: v for k, v in t.model_dump().items() if k not in ("at_height_m", "at_distance_m")
            },
            "start_s": 1.5,
            "end_s": None,
            "duration_s": 2.0,
        }
        for t in sc.gbas.threats
    ]
    updates: dict[str, Any] = {
        "scenario": {"duration_s": duration_s},
        "gbas": {"outages": outages, "threats": threats},
        "imu": {"faults": faults},
    }
    if campaign is not None:
        # a threat campaign's sweeps: from 1.5 s, two values each
        sweeps = [
            {
                "name": w.name,
                "parameter": w.parameter,
                "values": w.values[:2],
                **{k: v for k, v in w.threat.items() if k not in _WHEN},
                "start_s": 1.5,
            }
            for w in sc.campaign.threat_sweeps
        ]
        updates["campaign"] = {**campaign, **({"threat_sweeps": sweeps} if sweeps else {})}
    return sc.with_updates(updates)


_WHEN = ("start_s", "at_height_m", "at_distance_m", "end_s", "duration_s")
