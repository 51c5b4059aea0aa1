"""Evaluation: metrics over trajectories, tables, plots, reports, vision benchmarks."""
