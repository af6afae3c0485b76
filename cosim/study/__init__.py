"""cosim.study."""
