"""Benchmarks of atdm-sitl, run from a source checkout (`atdm-sitl bench` runs harness.py)."""
