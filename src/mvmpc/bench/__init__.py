"""Benchmarks: speed reported as ratios against named baselines run in the same process.

Nothing here asserts a time; ``mvmpc bench`` prints and writes the figures.
"""
