"""Benchmarks: scripts that print tables (and write JSON and plots), not timed tests."""
