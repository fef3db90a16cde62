"""Benchmark suite: ``python -m benchmarks [--quick] [--only NAME] [--json PATH]``."""
