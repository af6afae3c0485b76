"""cosim.sensors."""
