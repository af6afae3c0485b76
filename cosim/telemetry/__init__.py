"""cosim.telemetry."""
