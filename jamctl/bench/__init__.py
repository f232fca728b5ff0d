"""Measurement: benchmarks, the work-precision study and independent NumPy/SciPy baselines."""
