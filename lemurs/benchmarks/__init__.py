"""Benchmark suites for ``lemurs bench`` (one module per suite)."""
