"""Benchmarks and reproducibility checks: commands, never imported by the library."""
