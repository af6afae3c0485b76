"""Helpers shared by the test modules (on the path through pytest\x27s ``pythonpath``)."""
