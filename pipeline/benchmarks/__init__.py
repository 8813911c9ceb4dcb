"""Benchmarks and scale-out: the benchmark protocol (``protocol``), speed ratios (``speed``),
the Ray backend (``distributed``) and the data stage's scaling figures (``scaling``)."""
