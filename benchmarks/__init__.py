"""Benchmarks of are-ref: runnable modules (``python -m benchmarks.<name>``), not tests."""
