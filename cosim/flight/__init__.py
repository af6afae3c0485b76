"""cosim.flight."""
