"""LQR weight tuning: particle swarms, gradient refinement, sweeps and long runs."""
