"""cosim.nav."""
