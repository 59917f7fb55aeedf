"""Benchmarks: scripts that print figures (speed, accuracy); never timed tests."""
