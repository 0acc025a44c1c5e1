"""Benchmarks (`make bench`): ratios of two variants measured in one run, medians over repeats."""
