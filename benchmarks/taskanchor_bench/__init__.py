"""Benchmarks of the TaskAnchor system; results with their commands in benchmarks/results/."""
