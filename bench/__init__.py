"""Benchmark suite of a2cper_dist: ``python -m bench.run`` (see bench/README.md)."""
